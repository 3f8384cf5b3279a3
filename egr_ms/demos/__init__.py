"""Demonstrations: scripted experts (``egr_ms.demos.experts``); collection and curation land next."""

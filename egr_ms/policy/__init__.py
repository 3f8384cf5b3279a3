"""The model layer: the policy's config (``config``) and network (``model``), the training objective (``objective``)
and the methods that name its losses (``methods``), the normalisers (``normalize``), the corruption operators
(``corruption``) and the checkpoint runner that evaluation and serving use (``runner``). Imports nothing itself:
``methods`` and ``config`` stay importable without torch."""

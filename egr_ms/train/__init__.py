"""Training: the loop (``trainer``), checkpoints and the inference wrapper (``checkpoint``), the CLI (``__main__``)."""

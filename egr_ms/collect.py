"""Entry point: ``python -m egr_ms.collect`` (demonstrations) and ``python -m egr_ms.collect curate`` (benchmark).

The code lives in ``egr_ms.demos.collect`` and ``egr_ms.demos.curate``; run with ``--help`` for the options.
"""

from egr_ms.demos.collect import main

if __name__ == "__main__":
    main()

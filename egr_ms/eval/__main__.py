"""Entry point: ``python -m egr_ms.eval`` (Suite 1 / Suite 2) and ``python -m egr_ms.eval report``.

The code lives in ``egr_ms.eval.cli`` (evaluation) and ``egr_ms.analysis.report``; run with ``--help`` for the options.
"""

from egr_ms.eval.cli import main

if __name__ == "__main__":
    main()

"""Lets PyPI's torchvision import beside torch's CPU wheel; scripts/setup.sh installs it where needed.

PyPI's torchvision wheel is a CUDA build: its compiled ops (``_C.so``) link ``libtorch_cuda.so``, which the CPU
torch does not ship, so they do not load. torchvision then fails at import, on the two fake-kernel registrations
it does not guard by ``_has_ops()`` (``RuntimeError: operator torchvision::nms does not exist``). LeRobot's dataset
code uses only torchvision's pure-Python parts (transforms), so declaring those two operators' schemas, as the
compiled library would, is enough; calling them still fails. Where the compiled ops do load (a torchvision built
for the installed torch), nothing is declared.

setup.sh copies this file into the virtualenv's site-packages as ``_egr_ms_torchvision_cpu.py``, with a ``.pth``
line that imports it at start-up. That import only adds a finder to ``sys.meta_path`` (no torch import); the work
is done when torchvision itself is first imported.
"""

import sys
from importlib.machinery import EXTENSION_SUFFIXES, ExtensionFileLoader, FileFinder, PathFinder

_LIBRARY = None  # the torch.library.Library of the declared schemas (kept alive: dropping it undefines them)


def _declare_missing_ops(package_dir: str) -> None:
    global _LIBRARY
    import torch

    compiled = FileFinder(package_dir, (ExtensionFileLoader, EXTENSION_SUFFIXES)).find_spec("_C")
    try:
        torch.ops.load_library(compiled.origin)  # what torchvision does next; loading twice is a no-op
        return
    except (AttributeError, OSError):  # no _C, or one built for another torch
        pass
    if _LIBRARY is None:
        _LIBRARY = torch.library.Library("torchvision", "DEF")
        for op in ("nms", "qnms"):
            _LIBRARY.define(f"{op}(Tensor dets, Tensor scores, float iou_threshold) -> Tensor")


class _TorchvisionFinder:
    """Finds torchvision as usual and runs ``_declare_missing_ops`` just before its ``__init__``."""

    def find_spec(self, name, path=None, target=None):
        if name != "torchvision":
            return None
        spec = PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None or not spec.submodule_search_locations:
            return spec
        execute = spec.loader.exec_module

        def exec_module(module):
            _declare_missing_ops(spec.submodule_search_locations[0])
            execute(module)

        spec.loader.exec_module = exec_module
        return spec


if not any(isinstance(f, _TorchvisionFinder) for f in sys.meta_path):
    sys.meta_path.insert(0, _TorchvisionFinder())

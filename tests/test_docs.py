"""The user documents' relative links point at files that exist (README.md, results/history.md)."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")  # [text](target)


@pytest.mark.parametrize("doc", ["README.md", "results/history.md"])
def test_relative_links_resolve(doc):
    path = ROOT / doc
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)  # a link in a code block is not a link
    targets = [t for t in LINK.findall(text) if not re.match(r"[a-z]+://|#|mailto:", t)]
    assert targets, f"{doc} has no relative links: the pattern is wrong"
    missing = [t for t in targets if not (path.parent / t.split("#")[0]).exists()]
    assert not missing, f"{doc} links to files that do not exist: {missing}"


def test_the_readmes_python_blocks_compile_and_its_modules_exist():
    """Each ```python block of the README is valid Python (a fragment of a list is tried as a list item), and
    every ``python -m egr_ms...`` module it names exists (its own tests run the code: test_plugins' L1 method is
    the README's)."""
    import importlib.util

    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 6, "the README's python blocks were not found"
    for b in blocks:
        try:
            compile(b, "README.md", "exec")
        except SyntaxError:
            compile(f"[{b}]", "README.md", "eval")  # a registry line such as the sensor's ``Sensor(...),``
    modules = set(re.findall(r"python -m (egr_ms[\w.]*)", text))
    assert {"egr_ms.collect", "egr_ms.train", "egr_ms.eval"} <= modules
    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    assert not missing, f"the README runs modules that do not exist: {missing}"

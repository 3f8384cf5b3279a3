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

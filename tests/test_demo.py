"""The demo report's text (the demo itself runs in ``make demo``, not in the tests: it trains)."""
from __future__ import annotations

import pytest

from vbc.demo import _report


@pytest.mark.parametrize("interior, caption", [(None, "(of 1140 possible)"), (903, "(903 interior of 1140 possible)")])
def test_simplices_caption_names_the_interior_count_only_when_it_was_counted(tmp_path, interior, caption):
    _report(tmp_path, dict(used=252, interior=interior, possible=1140), {}, {}, [], 1.0)
    md = (tmp_path / "report.md").read_text()
    assert f"The 252 virtual triangles kept for the 2D cage {caption}." in md
    assert "None" not in md and "None" not in (tmp_path / "report.html").read_text()

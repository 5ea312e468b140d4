"""The documentation: docs/extending.md's code runs as written; the README stays a landing
page; every guide page is in the site's table of contents; the gallery shows every figure
the commands wrote, and only figures that exist."""

import json
import re
from pathlib import Path

from nhcontrol import ESTIMATORS

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
DOC = DOCS / "extending.md"

#: Pages of the site that are not guide pages (landing, indexes, generated pages).
NOT_GUIDE = {"index", "guide", "install", "results", "gallery", "paper", "changelog"}


def test_extending_page_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", DOC.read_text(), flags=re.S)
    assert len(blocks) >= 4
    namespace = {"__name__": "__main__"}
    try:
        for code in blocks:
            exec(compile(code, str(DOC), "exec"), namespace)  # noqa: S102 - our own docs
    finally:
        if "dirty" in ESTIMATORS:
            ESTIMATORS.unregister("dirty")
    out = capsys.readouterr().out
    assert "fast dirty-derivative filter" in out
    assert "unknown estimator 'kalman'; registered: state, hgo" in out


def test_readme_is_a_landing_page():
    text = (ROOT / "README.md").read_text()
    lines = text.splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines; the site takes the rest"
    # the two commands, exactly as .ci/run runs the tests
    ci = (ROOT / ".ci" / "run").read_text()
    test_command = 'python -m pip install -e ".[test]" && python -m pytest -q'
    assert test_command in text and test_command in ci
    assert "nhcontrol reproduce" in text
    # no results tables and no development history
    assert not re.search(r"(?i)\bsession \d|load average|<!-- results", text)
    assert sum(line.startswith("|") for line in lines) == 0
    # the figure and the links into the site exist
    for target in re.findall(r"\]\(((?:docs|notebooks)/[^)#]*|[A-Z]+\.md|LICENSE)\)", text):
        assert (ROOT / target).exists() or (ROOT / target).with_suffix(".md").exists(), target


def _toctree_entries(page: Path) -> set[str]:
    """The documents a page's toctrees list (MyST fences), relative to docs/."""
    entries = set()
    for block in re.findall(r"```\{toctree\}\n(.*?)```", page.read_text(), flags=re.S):
        for line in block.splitlines():
            line = line.strip()
            if line and not line.startswith(":"):
                entries.add((page.parent.relative_to(DOCS) / line).as_posix().lstrip("./"))
    return entries


def test_every_guide_page_is_in_the_toctree():
    listed = _toctree_entries(DOCS / "guide.md")
    assert len(listed) >= 12
    pages = {p.stem for p in DOCS.glob("*.md")} - NOT_GUIDE
    assert pages - listed == set(), "guide pages missing from docs/guide.md's toctree"
    assert listed - pages == set(), "docs/guide.md lists pages that do not exist"
    top = _toctree_entries(DOCS / "index.md")
    assert {"install", "guide", "results", "gallery", "paper", "api/index",
            "notebooks/index", "changelog"} <= top
    notebooks = _toctree_entries(DOCS / "notebooks" / "index.md")
    assert {f"notebooks/{p.stem}" for p in (ROOT / "notebooks").glob("*.ipynb")} == notebooks


def test_the_gallery_shows_every_figure_the_commands_wrote():
    gallery = (DOCS / "gallery.md").read_text()
    shown = re.findall(r"```\{figure\} (\S+)", gallery)
    for rel in shown:
        assert (DOCS / rel).is_file(), f"the gallery shows a missing figure: {rel}"
    written = {p.relative_to(DOCS).as_posix() for p in (DOCS / "figures").glob("*/*")
               if p.suffix in (".png", ".gif")}
    assert written, "docs/figures/ holds no figures: run python docs/generate.py"
    assert written == set(shown), "run python docs/generate.py --pages"
    # every figure on the results page and the landing page exists too
    for page in ("results.md", "index.md"):
        for rel in re.findall(r"```\{figure\} (\S+)", (DOCS / page).read_text()):
            assert (DOCS / rel).is_file(), f"{page}: {rel}"


def test_rendered_notebooks_are_the_sources_with_outputs():
    """docs/notebooks/ holds notebooks/ executed: the same code cells, with outputs."""
    for src in sorted((ROOT / "notebooks").glob("*.ipynb")):
        done = DOCS / "notebooks" / src.name
        assert done.exists(), f"{done} missing: run python docs/generate.py --notebooks"
        a, b = (json.loads(p.read_text())["cells"] for p in (src, done))
        code = [("".join(c["source"]), c["cell_type"]) for c in a]
        assert code == [("".join(c["source"]), c["cell_type"]) for c in b], (
            f"{done.name} is not the current {src.name}: run python docs/generate.py "
            "--notebooks")
        outputs = sum(len(c.get("outputs", [])) for c in b if c["cell_type"] == "code")
        assert outputs > 0, f"{done.name} has no outputs"


def test_moving_average_removes_what_repeats_within_its_window():
    """Fig. 3 (d)'s torques: the average over one period of a sinusoid is zero, a constant
    stays itself, and the result keeps the samples' length."""
    import numpy as np

    from nhcontrol.plotting import moving_average
    t = np.arange(0, 10.0 + 1e-9, 1e-3)
    period = 2 * np.pi / 3.0
    y = 7.0 + 5.0 * np.sin(3.0 * t)
    avg = moving_average(t, y, period)
    assert avg.shape == t.shape
    inner = slice(len(t) // 5, -len(t) // 5)  # the full window, away from the ends
    np.testing.assert_allclose(avg[inner], 7.0, atol=5.0 * 2e-3)
    np.testing.assert_allclose(moving_average(t, np.full_like(t, 3.5), 0.2), 3.5, rtol=1e-12)


def test_clip_view_keeps_the_given_samples_and_drops_the_peaking():
    import matplotlib.pyplot as plt
    import numpy as np

    from nhcontrol.plotting import clip_view
    fig, ax = plt.subplots()
    true = np.sin(np.linspace(0, 6, 100))
    ax.plot(np.r_[true, 300.0])  # an estimate peaking far off
    lo, hi = clip_view(ax, [true], margin=0.1)
    assert ax.get_ylim() == (lo, hi)
    assert lo < true.min() and hi > true.max() and hi < 300.0
    plt.close(fig)

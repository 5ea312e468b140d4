"""``nhcontrol reproduce``: the paper's Figures 2-6 and Table 2, and where they differ.

Two groups, each writing its own files into the output folder:

- ``comparison``: Figures 2, 3 and 5, BSMC against the controller of the
  paper's reference [1] (:mod:`nhcontrol.paper.comparison`);
- ``outputfeedback``: Figures 4 and 6, Table 2 and the HGO's ε scaling
  (:mod:`nhcontrol.paper.outputfeedback`).

``results.md`` gathers the groups' markdown tables.
"""

from __future__ import annotations

from pathlib import Path

from ..io import result_set, write_text

__all__ = ["reproduce", "GROUPS"]


def _comparison(out):
    import os

    from .comparison import comparison_figures
    return comparison_figures(out, processes=min(4, os.cpu_count() or 1))


def _outputfeedback(out):
    from .outputfeedback import output_feedback_figures
    return output_feedback_figures(out)


#: Group name -> (figures it writes, function writing into a folder, returning the paths).
GROUPS = {"comparison": (("fig2", "fig3", "fig5"), _comparison),
          "outputfeedback": (("fig4", "fig6", "table2"), _outputfeedback)}


#: The files each group writes, declared to the result set before it runs.
_FILES = {"comparison": ("fig2.png", "fig2_minus20.png", "fig3_lemniscate.png", "fig3_circle.png",
                         "fig3_lemniscate_sigma0.0001.png", "fig3_circle_sigma0.0001.png",
                         "fig5.png", "fig5_minus20.png", "comparison.json", "comparison.md"),
          "outputfeedback": ("fig4.png", "fig6.png", "table2.json", "table2.md",
                             "eps_scaling.json", "eps_scaling.png")}


def _chosen(only) -> list[str]:
    if only is None:
        return list(GROUPS)
    known = set(GROUPS) | {f for figs, _ in GROUPS.values() for f in figs}
    wanted = {only} if isinstance(only, str) else set(only)
    if not wanted or wanted - known:
        raise ValueError(f"unknown or no figure(s) {sorted(wanted - known)}; choose from "
                         f"{sorted(known)}")
    return [g for g, (figs, _) in GROUPS.items() if g in wanted or wanted & set(figs)]


def reproduce(out_dir, only=None) -> list[Path]:
    """Write the paper's figures and tables into ``out_dir``, as one result set.

    The groups' files are written whole or not at all
    (:func:`nhcontrol.io.result_set`). With ``only``, the files that an
    earlier run wrote for the other groups are kept, and ``results.md``
    gathers the markdown tables of every group in the set: only tables the
    toolbox wrote (the manifest lists them), never a user's notes,
    leftovers or links.

    Parameters
    ----------
    out_dir : path
    only : list of str, optional
        Group names or figure names (``fig2`` … ``fig6``, ``table2``); the
        groups that contain them run. Default: everything.

    Returns
    -------
    list of Path
        The files of the set.

    Raises
    ------
    ValueError
        An unknown name or an empty ``only``; an output folder that cannot
        take the files.
    """
    chosen = _chosen(only)
    previous_groups = _previous_groups(out_dir)
    kept = {g: names for g, names in previous_groups.items() if g not in chosen}
    with result_set(out_dir, command="reproduce",
                    keep=[n for names in kept.values() for n in names],
                    names=[n for g in chosen for n in _FILES.get(g, ())] + ["results.md"]) as rs:
        groups = dict(kept)
        for name in chosen:
            groups[name] = [Path(p).name for p in GROUPS[name][1](rs.dir)]
        rs.meta["groups"] = groups
        tables = [(rs.dir if g in chosen else rs.out) / n
                  for g in GROUPS if g in groups for n in groups[g] if n.endswith(".md")]
        if tables:
            text = "\n\n".join(p.read_text().strip() for p in tables)
            write_text("# Reproduced results\n\n" + text + "\n", rs.file("results.md"))
    return rs.paths


def _previous_groups(out_dir) -> dict:
    """The groups of the set in ``out_dir`` and their files, from its manifest: only the
    files it proves (:func:`nhcontrol.io.proven`), whose tables ``results.md`` may gather."""
    from ..io import proven, read_manifest
    groups = read_manifest(out_dir).get("groups", {})
    if not isinstance(groups, dict):
        return {}
    return {g: proven(out_dir, [n for n in v if isinstance(n, str)])
            for g, v in groups.items() if g in GROUPS and isinstance(v, list)}

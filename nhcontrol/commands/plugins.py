"""``nhcontrol plugins``: the registered blocks, where each came from, and what failed to load."""

from __future__ import annotations

import argparse
import warnings

from ..exceptions import PluginWarning
from ..registry import REGISTRIES


def add_parser(sub) -> argparse.ArgumentParser:
    groups = ", ".join(r.group for r in REGISTRIES)
    return sub.add_parser(
        "plugins", help="list the registered blocks, where each came from, and the plugins "
                        "that failed to load",
        description="List every registry's entries (controllers, estimators, references, "
                    "systems, actuators) with their origin: built-in (the module registering "
                    "it), a plugin (its distribution and entry point) or registered at run "
                    "time; then the entry points that failed to load, with the reason. "
                    f"Installed packages add blocks through the entry-point groups {groups}. "
                    "Exit status 0, also when a plugin failed.")


def report() -> list[str]:
    """The lines ``nhcontrol plugins`` prints."""
    lines, failures = [], []
    for registry in REGISTRIES:
        names = list(registry)
        lines.append(f"{registry.kind}s (entry-point group {registry.group}):")
        width = max(map(len, names), default=0)
        lines += [f"  {n:<{width}}  {registry.origin(n)}" for n in names]
        failures += registry.failures
    lines.append(f"failed to load: {len(failures) or 'none'}")
    lines += [f"  {f}" for f in failures]
    return lines


def run(args) -> int:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PluginWarning)  # listed as failures instead
        lines = report()
    print("\n".join(lines))
    return 0

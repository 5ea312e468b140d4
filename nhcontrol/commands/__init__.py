"""Sub-commands of the ``nhcontrol`` CLI, one module each.

Each module has ``add_parser(subparsers)`` (returning its parser) and
``run(args) -> int``. Add a command by adding its module name here.
"""

COMMANDS = ["simulate", "reproduce", "analyze", "montecarlo"]

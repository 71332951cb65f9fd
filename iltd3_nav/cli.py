"""``iltd3``: one entry point, one subcommand per job. Each subcommand owns its flags (``iltd3 CMD --help``).

Subcommands are imported lazily so ``iltd3 --help`` and light commands do not pay for torch or rclpy.
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import re
import sys
import textwrap
from importlib import metadata

# name -> (module whose main(argv) runs it, one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("iltd3_nav.demo", "closed-loop demo: sim node + navigator drive to goals in the test world"),
    "train": ("iltd3_nav.training", "train il / ddpg / td3 / td3-lstm / il-td3 in the simulator"),
    "evaluate": ("iltd3_nav.evaluation", "evaluate a model (or baseline) on the 50 fixed test runs"),
    "reproduce": ("iltd3_nav.reproduce", "train and evaluate every method; write results/table2.*"),
    "export": ("iltd3_nav.export", "export a run or checkpoint to one self-describing model file"),
    "dataset": ("iltd3_nav.dataset", "bags (MCAP, sqlite3, ROS 1) -> training arrays (.npz)"),
    "demos": ("iltd3_nav.demos", "record expert demonstrations through the sim node and the recorder"),
    "replay": ("iltd3_nav.replay", "play a bag through the running navigator and record its commands"),
    "goal": ("iltd3_nav.send_goal", "send the running navigator a goal (or --cancel) and follow its status"),
    "render": ("iltd3_nav.sim.render", "render a world or an episode to PNG/GIF"),
}


class HelpFormatter(argparse.HelpFormatter):
    """Every ``iltd3 CMD --help``: descriptions keep their paragraphs and examples (docstring markup ``x`` reads
    as `x`), and a flag's default is appended where it says something: not for one-way switches (``--no-x``),
    required flags, empty defaults, or help texts that already name their default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        switch = action.nargs == 0 and not isinstance(action, argparse.BooleanOptionalAction)  # --no-x: no default
        if (action.required or switch or default in (None, argparse.SUPPRESS, "", [], ()) or "default" in text
                or not action.option_strings):
            return text
        shown = " ".join(map(str, default)) if isinstance(default, list | tuple) else default
        return f"{text} (default: {str(shown).replace('%', '%%')})".lstrip()

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        """Prose paragraphs (and each "- " item) re-wrapped to the terminal; indented blocks kept as written."""
        blocks = []
        for block in re.split(r"\n\s*\n", text.replace("``", "`").strip("\n")):
            if block[:1].isspace():  # an example command line
                blocks.append("\n".join(indent + line for line in block.splitlines()))
                continue
            items = re.split(r"\n(?=- )", block)
            blocks.append("\n".join(textwrap.fill(" ".join(item.split()), width, initial_indent=indent,
                                                   subsequent_indent=indent + "  " * item.startswith("- "),
                                                   break_on_hyphens=False, break_long_words=False)
                                     for item in items))
        return "\n\n".join(blocks)


def version() -> str:
    try:
        return metadata.version("iltd3_nav")
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def usage() -> str:
    width = max(map(len, SUBCOMMANDS))
    lines = ["usage: iltd3 COMMAND [ARGS...]   (iltd3 COMMAND --help for its flags; iltd3 --version)", "",
             "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in SUBCOMMANDS.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv:  # a usage error, as argparse's are: status 2
        print(usage(), file=sys.stderr)
        return 2
    if argv[0] in ("-h", "--help"):
        print(usage())
        return 0
    if argv[0] == "--version":
        print(f"iltd3_nav {version()}")
        return 0
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        close = difflib.get_close_matches(name, SUBCOMMANDS, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        print(f"iltd3: unknown command {name!r}{hint}\n\n{usage()}", file=sys.stderr)
        return 2
    module, _ = SUBCOMMANDS[name]
    return int(importlib.import_module(module).main(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())

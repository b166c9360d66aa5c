"""`robocloud`: a small dispatcher; each subcommand lives in its own module.

To add one: append (name, module path, help) to SUBCOMMANDS; the module provides
`add_arguments(parser)` and `run(args) -> int`. Modules are imported only when chosen.
"""

from __future__ import annotations

import argparse
import importlib
import sys

SUBCOMMANDS: list[tuple[str, str, str]] = [
    ("cloud-sim", "edge_server.cloud.simulator.cli", "run the local public-cloud simulator"),
    ("train", "edge_server.training.train_cmd", "build training views, fit and export recognisers"),
    ("classes", "edge_server.training.classes_cmd", "what a model knows, how well, from where"),
    ("label", "edge_server.training.label_cmd", "teach a class from a recorded mission's views"),
    ("eval", "edge_server.training.eval_cmd", "eval views: 3D recognisers; eval detection: 2D"),
    # two-word entries win over their first word: `robocloud eval detection ...`
    ("eval detection", "edge_server.detection.eval_detection", "evaluate the 2D detection path"),
    ("eval learning", "edge_server.knowledge.eval_learning", "evaluate the knowledge loop"),
    ("map", "edge_server.map.cli", "map import FILE / map export DIR: objects JSON, ROS PGM+YAML"),
    ("recognise", "edge_server.eval.recognise_cmd", "recognise one object's views as the daemon"),
    ("eval openset", "edge_server.eval.openset_cmd", "open-set confidence: unfamiliar objects"),
    ("eval missions", "edge_server.eval.missions_cmd", "missions on generated rooms, per variant"),
    ("backup", "edge_server.backup_cmd", "online backup of the edge's SQLite files"),
    ("restore", "edge_server.restore_cmd", "restore them (refused while the daemon runs)"),
    ("replay", "edge_server.viz.replay_cmd", "an LCM log as a Rerun recording (.rrd)"),
]


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    parser = argparse.ArgumentParser(prog="robocloud")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, _module, help_text in SUBCOMMANDS:
        if " " not in name:
            sub.add_parser(name, help=help_text, add_help=False)
    if not argv or argv[0] in ("-h", "--help"):
        parser.print_help()
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if len(argv) > 1 and any(s[0] == f"{argv[0]} {argv[1]}" for s in SUBCOMMANDS):
        name, rest = f"{argv[0]} {argv[1]}", argv[2:]
    entry = next((s for s in SUBCOMMANDS if s[0] == name), None)
    if entry is None:
        parser.parse_args(argv)  # prints the usage error and exits 2
        return 2
    module = importlib.import_module(entry[1])
    p = argparse.ArgumentParser(prog=f"robocloud {name}", description=entry[2])
    module.add_arguments(p)
    return int(module.run(p.parse_args(rest)))


if __name__ == "__main__":
    raise SystemExit(main())

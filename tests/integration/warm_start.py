"""Helper process of the fault tests: run a ``goalswarm`` command at a given moment, imports done.

    python tests/integration/warm_start.py --at MONOTONIC_S --preload sentence_transformers -- detector ...

Imports the ``--preload`` modules (comma-separated) and the CLI, prints ``warm``, sleeps until
``time.monotonic()`` reaches ``--at`` (the clock is system-wide, so the test's and this process's
agree), then runs ``goalswarm ARGS`` in this process and exits with its status. A restarted detector
server thus comes back at the moment the test chose, not 5-10 s later while Python imports torch:
what the test measures is the outage it made, plus the server's own start (model, bind).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--at", type=float, required=True, help="time.monotonic() at which to start")
    p.add_argument("--preload", default="", help="modules to import first, comma-separated")
    p.add_argument("args", nargs=argparse.REMAINDER, help="-- then the goalswarm arguments")
    ns = p.parse_args()
    args = ns.args[1:] if ns.args[:1] == ["--"] else ns.args
    for name in filter(None, ns.preload.split(",")):
        importlib.import_module(name)
    from companion.cli import main as goalswarm

    print("warm", flush=True)
    delay = ns.at - time.monotonic()
    if delay > 0:
        time.sleep(delay)
    return goalswarm(args)


if __name__ == "__main__":
    sys.exit(main())

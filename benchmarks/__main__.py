"""``python -m benchmarks [NAME ...]``: run every stage benchmark (or the named ones).

Each ``*_bench`` module prints its figures; those whose ``main()`` returns them (a JSON-able dict,
ratios against a baseline measured in the same run) are written to ``benchmarks/results.json``,
one entry per benchmark with its wall time and the machine's load before and after (a partial run
replaces only its own entries). The README's figures come from that file.
"""

from __future__ import annotations

import datetime
import importlib
import inspect
import json
import os
import platform
import pkgutil
import sys
import time
from pathlib import Path
from typing import Any

import benchmarks

RESULTS = Path(__file__).with_name("results.json")


def _machine() -> dict[str, Any]:
    import cv2
    import numpy

    return {"cpus": os.cpu_count(), "python": platform.python_version(), "numpy": numpy.__version__,
            "opencv": cv2.__version__, "platform": platform.platform()}


def main(argv: list[str] | None = None) -> int:
    names = sorted(m.name for m in pkgutil.iter_modules(benchmarks.__path__) if m.name.endswith("_bench"))
    wanted = argv if argv else names
    unknown = sorted(set(wanted) - set(names))
    if unknown:
        print(f"unknown benchmark {', '.join(unknown)}; expected some of {', '.join(names)}", file=sys.stderr)
        return 2
    previous = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    results = previous.get("benchmarks", {})
    for name in wanted:
        print(f"== {name}")
        run = importlib.import_module(f"benchmarks.{name}").main
        load = os.getloadavg()
        start = time.perf_counter()
        figures = run([]) if "argv" in inspect.signature(run).parameters else run()
        seconds = time.perf_counter() - start
        print(f"   ({seconds:.1f} s)\n")
        results[name] = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                         "seconds": round(seconds, 1), "load_before": [round(x, 2) for x in load],
                         "load_after": [round(x, 2) for x in os.getloadavg()], "figures": figures}
    document = {"machine": _machine(), "benchmarks": dict(sorted(results.items()))}
    tmp = RESULTS.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(document, indent=1, default=float) + "\n")
    tmp.replace(RESULTS)
    print(f"figures in {RESULTS}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))

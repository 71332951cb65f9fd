"""What a navigator's start-up pays for its model: importing the runtime and ``NavigationPolicy.load``.

    python bench/model_load.py [--model models/iltd3.pt] [--repeat 5]

Each run is a fresh Python process (as a node start is), timing ``import iltd3_nav.runtime`` and then either
the load of ``--model`` as shipped (its stored numpy decision step: numpy alone) or what the load of a file
exported before that step was stored pays instead of it: importing torch, loading the TorchScript module, and
fusing and checking the step (``NumpyStep.from_module(load_module(path))``). Prints the median of ``--repeat``
runs of each, the ratio, and whether torch got imported.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from pathlib import Path

from iltd3_nav.cli import HelpFormatter

PROBE = """
import json, sys, time
start = time.perf_counter()
from iltd3_nav.runtime import NavigationPolicy, NumpyStep, load_module
imported = time.perf_counter()
if sys.argv[2] == "stored":
    NavigationPolicy.load(sys.argv[1])
else:
    NumpyStep.from_module(load_module(sys.argv[1]))
print(json.dumps({"import_ms": 1e3 * (imported - start), "load_ms": 1e3 * (time.perf_counter() - imported),
                  "torch": "torch" in sys.modules}))
"""


def timed(model: Path, variant: str, repeat: int) -> dict:
    runs = [json.loads(subprocess.run([sys.executable, "-c", PROBE, str(model), variant], capture_output=True,
                                      text=True, check=True).stdout) for _ in range(repeat)]
    return {"import_ms": statistics.median(r["import_ms"] for r in runs),
            "load_ms": statistics.median(r["load_ms"] for r in runs), "torch": runs[0]["torch"]}


def main() -> None:
    parser = argparse.ArgumentParser(formatter_class=HelpFormatter, description=__doc__.split("\n\n")[0])
    parser.add_argument("--model", type=Path, default=Path("models/iltd3.pt"), help="exported model file")
    parser.add_argument("--repeat", type=int, default=5, help="fresh processes per variant (medians printed)")
    args = parser.parse_args()
    results = {name: timed(args.model, variant, args.repeat)
               for name, variant in (("stored numpy step", "stored"), ("fused at load (older file)", "fused"))}
    print(f"{args.model}: import iltd3_nav.runtime + NavigationPolicy.load, medians of {args.repeat} fresh processes")
    for name, r in results.items():
        print(f"  {name:28s} import {r['import_ms']:7.1f} ms   load {r['load_ms']:7.1f} ms   torch imported: "
              f"{r['torch']}")
    stored, fused = results.values()
    print(f"  load ratio (older / stored): {fused['load_ms'] / stored['load_ms']:.0f}x")


if __name__ == "__main__":
    main()

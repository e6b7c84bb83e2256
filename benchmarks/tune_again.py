"""``tune`` called twice on the same problem in one process (a notebook's next cell, another seed),
per method: the second call reuses the first's programs instead of tracing and compiling them again.

  python -m benchmarks.tune_again [--draws 4] [--duration 1.0] [--steps 3]

The free-space task (``jaximp.tasks.free_space``: ``draws`` moves of ``duration`` s on the realistic
plant), ``steps`` generations or gradient steps per call, the second call with another seed.
Prints each call's wall time and the ratio, and how many traces and compilations JAX reported
during each call (with the compilations' seconds; traces nest, so their times would overlap);
writes benchmarks/results/tune_again.json.
"""

import argparse
import collections
import json
import time
from pathlib import Path

import jax

from jaximp import tasks


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--draws", type=int, default=4)
    parser.add_argument("--duration", type=float, default=1.0)
    parser.add_argument("--steps", type=int, default=3)
    args = parser.parse_args()
    task = tasks.free_space(draws=args.draws, held_out=1, duration=args.duration)
    spent = collections.Counter()

    def listen(event, seconds, **kw):
        for kind in ("jaxpr_trace", "backend_compile"):
            if kind in event:
                spent[kind] += 1
                spent[kind + "_s"] += seconds

    jax.monitoring.register_event_duration_secs_listener(listen)
    rows = []
    print(f"free-space task, {args.draws} draws of {args.duration:g} s, {args.steps} steps per call")
    print(f"{'method':<9} {'call':<7} {'wall s':>8} {'traces':>7} {'compiles':>9} {'compile s':>10}")
    for method in ("cmaes", "gradient"):
        calls = []
        for call, seed in (("first", 0), ("second", 1)):
            spent.clear()
            start = time.perf_counter()
            task.tune(method=method, steps=args.steps, seed=seed)
            calls.append(dict(call=call, wall_s=time.perf_counter() - start, traces=spent["jaxpr_trace"],
                              compiles=spent["backend_compile"], compile_s=spent["backend_compile_s"]))
            c = calls[-1]
            print(f"{method:<9} {call:<7} {c['wall_s']:>8.2f} {c['traces']:>7} {c['compiles']:>9} {c['compile_s']:>10.2f}")
        ratio = calls[0]["wall_s"] / calls[1]["wall_s"]
        print(f"{method:<9} first / second: {ratio:.1f}x")
        rows.append(dict(method=method, calls=calls, ratio=ratio))
    out = Path(__file__).parent / "results" / "tune_again.json"
    out.write_text(json.dumps(dict(draws=args.draws, duration_s=args.duration, steps=args.steps, rows=rows), indent=1) + "\n")


if __name__ == "__main__":
    main()

"""The fault campaign of issue #10: every fault from every published start, as a table.

    python benchmarks/fault_campaign.py [--gains reference|fast] [--duration S] [--jobs N]
                                        [--only NAME ...] [--json]

Runs :func:`epihome.experiments.faults.run_campaign` (the default scheme with P3-DX limits;
``fast`` = 4x the reference gains, what the default test suite uses) and prints
:func:`~epihome.experiments.faults.fault_table`, one row per run, or with ``--json`` one JSON
record per run. The reference campaign (45 runs, 450 s each) takes about 25 minutes on one
core; ``--jobs 2`` halves that. Exit status 1 if any run fails the campaign's rules.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from epihome.control.law import Gains
from epihome.experiments.faults import CASES, fault_table, run_campaign

GAINS = {"reference": Gains(), "fast": Gains(k_rho=0.12, k_phi=0.4, k_alpha=0.8)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gains", choices=sorted(GAINS), default="reference")
    ap.add_argument("--duration", type=float, default=None, help="s (450 reference, 150 fast)")
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--only", nargs="+", metavar="NAME", choices=[c.name for c in CASES])
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    duration = args.duration or (450.0 if args.gains == "reference" else 150.0)
    cases = [c for c in CASES if args.only is None or c.name in args.only]
    results = run_campaign(cases, gains=GAINS[args.gains], duration_s=duration, jobs=args.jobs)
    if args.json:
        for r in results:
            print(json.dumps({**dataclasses.asdict(r), "passed": r.passed}))
    else:
        print(fault_table(results))
    return 0 if all(r.passed for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())

"""``gcs campaign SPEC.yaml``: run a campaign document to its end (resuming where its folder left off), report."""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from gcs.campaign.document import CampaignError


def print_summary(s: dict) -> None:
    print(f"\n{s['done']} of {s['tasks']} tasks done, {s['passed']} passed")
    for r in s["pass_rates_overall"] + s["pass_rates"]:
        what = " ".join(str(v) for k, v in r.items() if k not in ("passed", "n", "rate", "ci_low", "ci_high"))
        print(f"  {what:<32} {r['passed']:>5} / {r['n']:<5} {r['rate']:6.1%}  (95 % {r['ci_low']:.1%}-"
              f"{r['ci_high']:.1%})")
    for group, metrics in s["statistics"].items():
        print(f"  {group}: " + ", ".join(f"{m} {v['mean']:.3g} [{v['ci_low']:.3g}, {v['ci_high']:.3g}]"
                                         for m, v in list(metrics.items())[:6]
                                         if v["n"] and math.isfinite(v.get("ci_low", math.nan))))
    for w in s["worst"]:
        print(f"  worst: {w['title']}\n         {w['command']}")


def campaign_command(args) -> int:
    from gcs.campaign.runner import OUT, run_campaign

    try:
        summary = run_campaign(args.document, args.out, args.address, args.workers, args.engine,
                               progress=not args.quiet)
    except CampaignError as exc:
        print(f"error: {exc.source}: {len(exc.errors)} problem{'s' if len(exc.errors) > 1 else ''}", file=sys.stderr)
        for where, what in exc.errors:
            print(f"  {where or '(document)'}: {what}", file=sys.stderr)
        return 2
    except ValueError as exc:  # an engine that cannot start as asked
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"\nstopped: every finished task is stored in {args.out or OUT}; the same command again runs the "
              "rest", file=sys.stderr)
        return 130
    print_summary(summary)
    out = args.out or Path(OUT) / summary["name"]
    print(f"report: {out / 'index.html'} (every task: {out / summary['files']['csv']})")
    return 0


def _positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value}: a campaign needs at least one worker")
    return value


def add_commands(sub) -> None:
    p = sub.add_parser("campaign", help="run many missions (or trainings) from one document, locally or on Ray",
                       description="Expand a campaign document (maps, winds, formations, vehicle types, methods, "
                       "predictors, seeds; or vehicle types, networks and training settings) into tasks and run "
                       "them on a local Ray instance, on the Ray cluster at --address, or without Ray on this "
                       "machine's processes. Each result is stored as it arrives; the same command again skips "
                       "what is done. Writes a report (index.html, results.csv, plots) into the campaign's folder.")
    p.add_argument("document", type=Path, help="the campaign document (YAML or JSON; see docs/campaigns.md)")
    p.add_argument("--out", type=Path, help="the campaign's folder (default: out/campaigns/NAME)")
    p.add_argument("--address", help="a running Ray cluster (e.g. 127.0.0.1:6379); default: a local instance")
    p.add_argument("--workers", type=_positive, help="tasks at once (default: every CPU of the instance or cluster)")
    p.add_argument("--engine", choices=("ray", "processes"),
                   help="default: ray where it is installed, else this machine's processes")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=campaign_command)

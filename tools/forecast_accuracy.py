"""How well each planning-time source forecasts the link times SUMO realises: a background run's own
edgeData per 15-min slot (every vehicle) against the data's hourly times, the learned profile, and
the measurement ``--lead`` slots earlier held (shrunk towards the profile), and the planner's
forecast from it (also floored at the profile: :mod:`ridepool_sumo.forecast.stack`); at 15-min
resolution (a run's 5-min live intervals are not kept).

    python tools/forecast_accuracy.py RUN_DIR --hours 17 --lead 1 --figure results/congestion/figures/forecast_vs_realised.png

Prints, per source, the traversal-weighted p10 / median / p90 of forecast / realised over the
links driven in the hours' slots (those with a measurement ``--lead`` slots before), and the
traversal-weighted mean absolute error in seconds.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ridepool_sumo.forecast.profile import (
    PROFILE_EDGEDATA_FILE,
    load_profile,
    no_profile,
    profile_folder,
    shrunk_times,
)
from ridepool_sumo.forecast.stack import forecast_edge_times
from ridepool_sumo.scenario import build_scenario
from ridepool_sumo.sumo_io.outputs import read_edgedata
from ridepool_sumo.traffic.match import weighted_quantiles

SOURCES = ("data's hourly times", "learned profile", "measurement held, no floor", "forecast (held, floored)")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("run", type=Path, help="a SUMO background run folder (its sumo/edgedata-profile.xml)")
    p.add_argument("--hours", default="17", help="comma-separated clock hours evaluated")
    p.add_argument("--lead", type=int, default=1, help="slots between the measurement and the slot forecast")
    p.add_argument(
        "--figure", type=Path, default=None, help="forecast vs realised, per source, of the first slot evaluated"
    )
    args = p.parse_args()
    config = json.loads((args.run / "manifest.json").read_text())["config"]
    scenario = build_scenario(config["scenario"])
    net = scenario.planning_network
    profile = load_profile(profile_folder(scenario.name), net, "learn it")
    data = no_profile(net)
    realised = read_edgedata(args.run / "sumo" / PROFILE_EDGEDATA_FILE, scenario.sumo_edge_ids)
    hours = [int(h) for h in args.hours.split(",")]
    slots = sorted(b for b in realised if int(b // 3600) % 24 in hours)
    ratios: dict[str, list] = {s: [] for s in SOURCES}
    errors: dict[str, list] = {s: [] for s in SOURCES}
    weights, first = [], None
    for begin in slots:
        now = realised[begin]
        seen = now.traversals >= 1.0
        measured_at = begin - args.lead * profile.slot_s
        before = realised.get(measured_at)
        if before is None:
            continue
        seconds = np.where(before.traversals > 0, before.sampled_s, 0.0)
        held = shrunk_times(seconds, before.traversals, profile.edge_times(begin))
        forecast = forecast_edge_times(profile, np.array([begin]), before)[0]
        forecasts = (data.edge_times(begin), profile.edge_times(begin), held, forecast)
        for source, forecast in zip(SOURCES, forecasts):
            ratios[source].append(forecast[seen] / now.travel_time_s[seen])
            errors[source].append(np.abs(forecast[seen] - now.travel_time_s[seen]))
        weights.append(now.traversals[seen])
        if first is None:
            first = (begin, now.travel_time_s[seen], [f[seen] for f in forecasts], now.traversals[seen])
    w = np.concatenate(weights)
    print(
        f"{args.run.name}: {len(weights)} slots of hours {hours} at lead {args.lead}, {len(w):,} link-slots driven, {w.sum():,.0f} traversals"
    )
    print(f"{'source':34s} {'forecast/realised p10 / median / p90':>38s} {'mean abs error [s]':>20s}")
    for source in SOURCES:
        q = weighted_quantiles(np.concatenate(ratios[source]), w)
        mae = float(np.average(np.concatenate(errors[source]), weights=w))
        print(f"{source:34s} {q[0]:>14.2f} / {q[1]:.2f} / {q[2]:.2f}        {mae:>12.1f}")
    if args.figure is not None:
        draw(first, args.figure)


def draw(first, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    begin, real, forecasts, w = first
    fig, axes = plt.subplots(1, len(SOURCES), figsize=(17, 4.4), sharex=True, sharey=True)
    lo, hi = 1.0, float(np.quantile(real, 0.995)) * 1.5
    for ax, source, forecast in zip(axes, SOURCES, forecasts):
        ax.scatter(real, forecast, s=2 + 3 * np.sqrt(w), alpha=0.25, color="tab:blue", linewidths=0)
        ax.plot([lo, hi], [lo, hi], color="grey", lw=1)
        ax.set(xscale="log", yscale="log", xlim=(lo, hi), ylim=(lo, hi), title=source, xlabel="realised by SUMO [s]")
    axes[0].set_ylabel("forecast [s]")
    h, m = divmod(int(begin) // 60, 60)
    fig.suptitle(
        f"Link times of the slot {h % 24:02d}:{m:02d}-{h % 24:02d}:{m + 15:02d}, forecast vs realised (size: traversals)"
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"figure: {path}")


if __name__ == "__main__":
    main()

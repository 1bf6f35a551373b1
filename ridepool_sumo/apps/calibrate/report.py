"""The background calibration's report: per hour the match to the data and the rounds it took."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from ridepool_sumo.traffic.volumes import proxy_result

log = logging.getLogger(__package__)


def _floor_text(record: dict) -> str:
    floor = record.get("free_flow_route_median")  # absent in an hour stored before it was recorded
    return "–" if floor is None else f"{floor:.2f}"


def write_report(doc: dict, folder: Path) -> None:
    """``report.md`` (the hourly match table) and ``hourly_match.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    hours = {int(h): v for h, v in doc["hours"].items()}
    s = doc["settings"]
    lines = [
        f"# Background traffic calibration: {doc['scenario']}",
        "",
        f"Volumes of background trips per clock hour, calibrated so that the median realised / data time over {s['od_routes']} random routes "
        f"is 1 (goal: within ±10 %; stop at ±{100 * s['tolerance']:.0f} % or when a call's rounds are used up, {s['rounds']} in the last call), with a fleet on the road: "
        f"*proxy*: {doc['fleet_proxy_trips_per_hour']:.0f} trips per hour of the OD model on top; *fleet*: the controller's own runs "
        "with the calibration fleet (size, policy, day), starting from the proxy's volume. Realised / data (p10 / median / p90):",
        "",
        "| hour | with | trips / h | routes | edges (flow-weighted) | edges seen | rounds | proxy: trips / h, route median | free flow alone: route median |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for h, v in sorted(hours.items()):
        r, e = v["routes_p10_median_p90"], v["edges_p10_median_p90"]
        f, p = v.get("fleet"), proxy_result(v)
        with_ = (
            (
                f"fleet {f['size']:,} {f['policy']} {f['date']}"
                + (f" over {f['window'][0]:02d}-{f['window'][1]:02d} h" if "window" in f else "")
            )
            if f
            else "proxy"
        )
        with_ += " (adopted)" if "adopted" in v else ""
        lines.append(
            f"| {h:02d} | {with_} | {v['volume']:,.0f} | {r[0]:.2f} / **{r[1]:.2f}** / {r[2]:.2f} | {e[0]:.2f} / **{e[1]:.2f}** / {e[2]:.2f} "
            f"| {v['edges_seen']} | {len(v['history'])} | {p['volume']:,.0f}, {p['routes_p10_median_p90'][1]:.2f} | {_floor_text(v)} |"
        )
    within = [h for h, v in hours.items() if abs(v["routes_p10_median_p90"][1] - 1.0) <= 0.10]
    floors = [h for h, v in hours.items() if v.get("free_flow_route_median", 0.0) > 1.10]
    adopted = sorted({(v["adopted"]["from"], v["adopted"]["on"]) for v in hours.values() if "adopted" in v})
    lines += [
        "",
        f"Route median within ±10 %: {len(within)} of {len(hours)} calibrated hours. Hours not listed are not calibrated.",
        "*Free flow alone*: the route median of an empty network, the floor no background volume goes below"
        + (
            f"; above 1.10 at {', '.join(f'{h:02d}' for h in sorted(floors))} h, whose shortest routes in the data are faster than free flow."
            if floors
            else "."
        ),
        "",
        *(
            f"*Adopted*: stored from `{src}` on {on} (same key: found on the same inputs elsewhere), not measured on this machine; "
            "a run's edgeData tells whether SUMO repeats it here."
            for src, on in adopted
        ),
        *([""] if adopted else []),
        "![hourly match](hourly_match.png)",
        "",
    ]
    (folder / "report.md").write_text("\n".join(lines))
    fig, ax = plt.subplots(figsize=(8, 4))
    hs = sorted(hours)
    for key, label, color, dx in (
        ("routes_p10_median_p90", "routes", "tab:blue", -0.1),
        ("edges_p10_median_p90", "edges (flow-weighted)", "tab:orange", 0.1),
    ):
        q = np.full((24, 3), np.nan)  # NaN at the hours not calibrated, so the line breaks there
        q[hs] = [hours[h][key] for h in hs]
        x = np.arange(24) + dx
        ax.errorbar(
            x,
            q[:, 1],
            yerr=[q[:, 1] - q[:, 0], q[:, 2] - q[:, 1]],
            fmt="o-",
            color=color,
            capsize=3,
            label=f"{label}: median, p10-p90",
        )
    refined = [h for h in hs if hours[h].get("fleet")]
    if refined:  # what the proxy alone gave at the hours the fleet refined
        ax.plot(
            refined,
            [proxy_result(hours[h])["routes_p10_median_p90"][1] for h in refined],
            "x",
            color="tab:blue",
            label="routes: median with the proxy",
        )
    floored = [h for h in hs if "free_flow_route_median" in hours[h]]
    ax.plot(
        floored,
        [hours[h]["free_flow_route_median"] for h in floored],
        "v",
        color="grey",
        label="routes: free flow alone (the floor)",
    )
    ax.axhspan(0.9, 1.1, color="grey", alpha=0.15, label="goal ±10 %")
    ax.set_xlim(-0.5, 23.5)  # the whole day, so that the hours not calibrated show
    ax.set_xticks(range(0, 24, 2))
    ax.set_xlabel("clock hour (not shown: not calibrated)")
    ax.set_ylabel("realised / data link time")
    ax.set_title(f"{doc['scenario']}: SUMO with background traffic vs the data's hourly times")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(folder / "hourly_match.png", dpi=120)
    plt.close(fig)

"""The paper study's sections: the grid's KPIs, the headlines against the published values, seeds, tau."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ridepool_sumo.apps.study import paper_values as paper
from ridepool_sumo.apps.study.collect import FLEET_FOR_BLOCK
from ridepool_sumo.apps.study.fleet_for import FleetAnswer
from ridepool_sumo.apps.study.report_parts import (
    MATCHING,
    PANELS,
    REBALANCING,
    change_pct,
    fmt,
    in_block,
    label,
    mean_sd,
    plot_panels,
    stats_table,
)


class PaperSections:
    """Sections of :class:`~ridepool_sumo.apps.study.report.Report` (``self.add``, ``self.figure``, ``self.table``, ``self.study``)."""

    def main(self, rows: pd.DataFrame) -> None:
        rows = rows[rows["seed"] == rows["seed"].min()]
        stats = mean_sd(rows, ["backend", "variant", "fleet"])
        order = {v: i for i, v in enumerate(MATCHING + REBALANCING[1:])}
        stats = stats.sort_values(
            ["backend", "variant", "fleet"], key=lambda c: c.map(order) if c.name == "variant" else c
        )
        days = sorted(rows["date"].unique())
        self.add(
            "## Main results",
            "",
            f"Test days: {', '.join(days)}; window {rows['start'].iloc[0]}–{rows['end'].iloc[0]}; seed {rows['seed'].min()}.",
            "",
        )
        self.add(stats_table(stats, ["backend", "variant", "fleet"]), "")
        for backend, s in stats.groupby("backend"):
            self.figure(
                plot_panels(
                    s,
                    MATCHING,
                    self.figures / f"matching_{backend}.png",
                    f"Matching policies ({backend} backend), mean ± sd over {len(days)} days",
                ),
                "matching KPIs vs fleet",
            )
            self.figure(
                plot_panels(
                    s,
                    REBALANCING,
                    self.figures / f"rebalancing_{backend}.png",
                    f"Rebalancing with NM-RL matching ({backend}), mean ± sd over {len(days)} days",
                ),
                "rebalancing KPIs vs fleet",
            )
        static = stats[stats["backend"] == stats["backend"].iloc[0]].set_index(["variant", "fleet"])
        self.headline_matching(static)
        self.headline_fleet_for()
        self.headline_rebalancing(static)
        self.rejections_by_hour(rows)

    def headline_matching(self, s: pd.DataFrame) -> None:
        self.add("### NM-RL vs myopic (change in % of myopic; paper's published value beside)", "")
        fleets = sorted({f for v, f in s.index if v == "nm-rl"} & {f for v, f in s.index if v == "myopic"})
        out = []
        for fleet in fleets:
            row = [fleet]
            for col, _heading, *_ in PANELS:
                ours = change_pct(s.loc[("nm-rl", fleet), f"{col}_mean"], s.loc[("myopic", fleet), f"{col}_mean"])
                published = paper.NMRL_VS_MYOPIC[col].get(fleet)
                row += [
                    fmt(ours, "{:+.1f}"),
                    fmt(published, "{:+.1f}"),
                    fmt(None if published is None else ours - published, "{:+.1f}"),
                ]
            out.append(row)
        cols = ["fleet"] + [f"{h.split(' [')[0]} {w}" for _, h, *_ in PANELS for w in ("ours", "paper", "diff")]
        self.add(pd.DataFrame(out, columns=cols).to_markdown(index=False, disable_numparse=True), "")
        pp = [
            f"{f}: {fmt((s.loc[('nm-rl', f), 'service_rate_mean'] - s.loc[('myopic', f), 'service_rate_mean']) * 100, '{:+.2f}')} pp"
            for f in fleets
        ]
        self.add("In percentage points of service: " + ", ".join(pp) + ".", "")

    def headline_fleet_for(self) -> None:
        spec = self.study.fleet_for
        if spec is None:
            return
        rows = in_block(self.table, FLEET_FOR_BLOCK)
        rows = rows[rows["seed"] == rows["seed"].min()] if len(rows) else rows
        ref = rows[(rows["variant"] == spec.reference) & (rows["fleet"] == spec.reference_fleet)]
        self.add(
            f"### Fleet {label(spec.policy)} needs to match {label(spec.reference)} at {spec.reference_fleet:,}", ""
        )
        if len(ref) < len(spec.dates):
            self.add(
                f"Not computed: the {spec.reference} runs at {spec.reference_fleet} on {', '.join(spec.dates)} are not all finished.",
                "",
            )
            return
        answer = FleetAnswer(float(ref["service_rate"].mean()))
        probed = rows[rows["variant"] == spec.policy].groupby("fleet")["service_rate"]
        answer.service = {int(f): float(m) for f, m in probed.mean().items() if probed.size()[f] == len(spec.dates)}
        if not answer.service:
            self.add("Not computed: no bisection runs yet (`python -m ridepool_sumo.study run` does them).", "")
            return
        self.add(
            f"Bisection over fleet size on {', '.join(spec.dates)} (step {spec.step}): {answer.line()}.",
            f"Probed: {', '.join(f'{f}: {v:.2%}' for f, v in sorted(answer.service.items()))}.",
            "",
        )
        if answer.fleet is not None:
            cut = (spec.reference_fleet - answer.fleet) / spec.reference_fleet * 100
            p = paper.FLEET_FOR
            paper_cut = (p["reference_fleet"] - p["fleet"]) / p["reference_fleet"] * 100
            self.add(
                f'Ours: {answer.fleet:,} vehicles, a fleet {cut:.1f} % smaller; paper: {p["fleet"]:,} ({paper_cut:.0f} %, "over 25 %"; '
                f"{p['service_at_fleet']} % vs {p['reference_service']} %). Difference: {cut - paper_cut:+.1f} points of fleet reduction.",
                "",
            )

    def headline_rebalancing(self, s: pd.DataFrame) -> None:
        self.add(
            '### Rebalancing vs NM-RL alone (change in % of NM-RL; paper: largest change over fleets, "up to")', ""
        )
        out = []
        for variant in REBALANCING[1:]:
            fleets = sorted({f for v, f in s.index if v == variant} & {f for v, f in s.index if v == "nm-rl"})
            if not fleets:
                continue
            for col, heading, *_ in PANELS:
                changes = {
                    f: change_pct(s.loc[(variant, f), f"{col}_mean"], s.loc[("nm-rl", f), f"{col}_mean"])
                    for f in fleets
                }
                published = paper.REBALANCING_VS_NMRL[variant][col]
                extreme = max(changes.values()) if published > 0 else min(changes.values())
                per = ", ".join(f"{f}: {fmt(c, '{:+.1f}')}" for f, c in changes.items())
                out.append(
                    [
                        label(variant),
                        heading.split(" [")[0],
                        per,
                        fmt(extreme, "{:+.1f}"),
                        fmt(published, "{:+.1f}"),
                        fmt(extreme - published, "{:+.1f}"),
                    ]
                )
        self.add(
            pd.DataFrame(
                out, columns=["policy", "KPI", "ours by fleet", "ours up to", "paper up to", "diff"]
            ).to_markdown(index=False, disable_numparse=True),
            "",
        )

    def rejections_by_hour(self, rows: pd.DataFrame) -> None:
        fleet = paper.PEAK_REJECTION_CUT["fleet"]
        at = rows[rows["fleet"] == fleet]
        if not len(at):
            return
        fig, ax = plt.subplots(figsize=(9, 4.5))
        curves = {}
        for variant, g in at.groupby("variant"):
            curves[variant] = np.mean(list(g["rejections_by_hour"]), axis=0)
            ax.plot(range(24), curves[variant], marker=".", label=label(variant))
        ax.set_xlabel("hour of submission")
        ax.set_ylabel("rejections per hour (mean over days)")
        ax.set_xticks(range(0, 24, 2))
        ax.grid(alpha=0.3)
        ax.legend()
        ax.set_title(f"Rejections by hour, fleet {fleet:,} ({at['backend'].iloc[0]})")
        fig.tight_layout()
        path = self.figures / f"rejections_by_hour_f{fleet}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        self.add(f"### Rejections by hour at {fleet:,} vehicles", "")
        self.figure(path, "rejections by hour")
        if {"myopic", "nm-rl"} <= set(curves):
            peak = int(np.argmax(curves["myopic"]))
            cut = change_pct(curves["nm-rl"][peak], curves["myopic"][peak])
            self.add(
                f"Myopic rejections peak at {peak}:00 ({curves['myopic'][peak]:.0f}/h); NM-RL changes them by {cut:+.1f} % (paper at 18:00: about {paper.PEAK_REJECTION_CUT['change']:+.0f} %).",
                "",
            )

    def seeds(self, rows: pd.DataFrame) -> None:
        date = rows["date"].iloc[0]
        rows = rows[rows["date"] == date]
        stats = mean_sd(rows, ["backend", "variant", "fleet"])
        self.add(
            "## Seed spread",
            "",
            f"{rows['seed'].nunique()} seeds (demand synthesis and initial positions) on {date}; ± is the sd over seeds.",
            "",
        )
        self.add(stats_table(stats, ["backend", "variant", "fleet"]), "")
        pivot = rows.pivot_table(index=["backend", "fleet", "seed"], columns="variant", values="service_rate")
        if {"myopic", "nm-rl"} <= set(pivot.columns):
            gain = (pivot["nm-rl"] - pivot["myopic"]) * 100
            g = gain.groupby(level=["backend", "fleet"]).agg(["mean", "std", "min", "max"]).reset_index()
            self.add(
                "NM-RL − myopic service per seed [pp]:",
                "",
                g.round(2).to_markdown(index=False, disable_numparse=True),
                "",
            )

    def tau(self, rows: pd.DataFrame) -> None:
        stats = mean_sd(rows, ["backend", "variant", "fleet", "rebalance_every_s"])
        self.add("## Rebalancing interval τ (NM-RL R-RL)", "", f"Days: {', '.join(sorted(rows['date'].unique()))}.", "")
        self.add(stats_table(stats, ["variant", "fleet", "rebalance_every_s"]), "")
        fig, axes = plt.subplots(1, 3, figsize=(13, 4))
        for fleet, s in stats.groupby("fleet"):
            s = s.sort_values("rebalance_every_s")
            for ax, (col, heading, scale) in zip(
                axes,
                (
                    ("vmt_per_passenger_min", "VMT per passenger [veh-min]", 1.0),
                    ("mean_wait_s", "mean wait [min]", 1 / 60),
                    ("service_rate", "service rate [%]", 100.0),
                ),
            ):
                ax.plot(s["rebalance_every_s"] / 60, s[f"{col}_mean"] * scale, marker="o", label=f"{fleet:,} vehicles")
                ax.set_xscale("log")
                ax.set_xticks([0.5, 1, 2, 5, 10], ["0.5", "1", "2", "5", "10"])
                ax.set_xlabel("rebalancing interval τ [min]")
                ax.set_ylabel(heading)
                ax.grid(alpha=0.3)
        axes[0].legend()
        fig.suptitle("Rebalancing interval τ of NM-RL R-RL: VMT per passenger against wait and service")
        fig.tight_layout()
        path = self.figures / "tau_tradeoff.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        self.figure(path, "tau trade-off")

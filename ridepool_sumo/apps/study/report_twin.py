"""The SUMO twin's sections: each policy on SUMO next to static, and NM-RL with a SUMO-learned table."""

from __future__ import annotations

from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from ridepool_sumo.apps.study.report_parts import LABELS, PANELS, fmt, in_block, label, mean_sd, stats_table


class TwinSections:
    """Sections of :class:`~ridepool_sumo.apps.study.report.Report` (``self.add``, ``self.figure``, ``self.table``, ``self.study``)."""

    def twin(self, rows: pd.DataFrame) -> None:
        seed0 = rows[rows["seed"] == rows["seed"].min()]
        stats = mean_sd(seed0, ["variant", "fleet", "backend"])
        windows = sorted(set(zip(rows["start"], rows["end"])))
        self.add(
            "## The SUMO twin: static vs SUMO",
            "",
            f"Days {', '.join(sorted(rows['date'].unique()))}; window{'s' if len(windows) > 1 else ''} {', '.join(f'{a}–{b}' for a, b in windows)}; seed {rows['seed'].min()} (± over days where there are several).",
            "",
        )
        self.add(stats_table(stats, ["variant", "fleet", "backend"]), "")
        self.figure(self.plot_twin(stats), "static vs SUMO KPIs")
        sumo = rows[rows["backend"] == "sumo"]
        if len(sumo):
            self.add(
                f"Broken promises under SUMO: {int(sumo['late_pickups'].sum()):,} late pickups and {int(sumo['late_dropoffs'].sum()):,} late drop-offs of {int(sumo['served'].sum()):,} served.",
                "",
            )
        gains = {}
        for (backend, fleet), g in rows.groupby(["backend", "fleet"]):
            per = g.pivot_table(index=["date", "seed"], columns="variant", values="service_rate")
            if "myopic" not in per:
                continue
            for variant in [v for v in per.columns if v != "myopic"]:
                d = (per[variant] - per["myopic"]).dropna() * 100
                gains[(fleet, variant, backend)] = (d.mean(), d.std(ddof=1) if len(d) > 1 else float("nan"), len(d))
        out = []
        for fleet, variant in sorted(
            {(f, v) for f, v, _ in gains}, key=lambda k: (k[0], list(LABELS).index(k[1]) if k[1] in LABELS else 99)
        ):
            cells = [fleet, label(variant)]
            for backend in ("static", "sumo"):
                m, sd, n = gains.get((fleet, variant, backend), (float("nan"), float("nan"), 0))
                cells.append(fmt(m, "{:+.2f}") + ("" if not np.isfinite(sd) else f" ± {sd:.2f}") + f" ({n})")
            st, su = (
                gains.get((fleet, variant, "static"), (np.nan,))[0],
                gains.get((fleet, variant, "sumo"), (np.nan,))[0],
            )
            cells.append(fmt(su / st * 100 if np.isfinite(st) and st else None, "{:.0f} %"))
            out.append(cells)
        if out:
            self.add(
                "Service gain over myopic [percentage points] in each world: mean ± sd over paired runs (days, seeds), number of pairs in brackets; the last column is the share of the static gain that SUMO keeps.",
                "",
            )
            self.add(
                pd.DataFrame(out, columns=["fleet", "policy", "static", "SUMO", "SUMO keeps"]).to_markdown(
                    index=False, disable_numparse=True
                ),
                "",
            )

    def plot_twin(self, stats: pd.DataFrame) -> Path:
        """Per fleet (columns) and KPI (rows): a bar pair static | SUMO for each policy."""
        fleets = sorted(stats["fleet"].unique())
        variants = [v for v in LABELS if v in set(stats["variant"])]
        fig, axes = plt.subplots(
            len(PANELS), len(fleets), figsize=(4.5 * len(fleets), 2.6 * len(PANELS)), squeeze=False, sharex=True
        )
        x = np.arange(len(variants))
        for c, fleet in enumerate(fleets):
            for r, (col, heading, scale, _) in enumerate(PANELS):
                ax = axes[r, c]
                for k, backend in enumerate(("static", "sumo")):
                    s = (
                        stats[(stats["fleet"] == fleet) & (stats["backend"] == backend)]
                        .set_index("variant")
                        .reindex(variants)
                    )
                    ax.bar(x + (k - 0.5) * 0.4, s[f"{col}_mean"] * scale, width=0.4, label=backend)
                ax.set_ylabel(heading)
                ax.grid(alpha=0.3, axis="y")
                if r == 0:
                    ax.set_title(f"{fleet:,} vehicles")
            axes[-1, c].set_xticks(x, [label(v) for v in variants], rotation=30, ha="right")
        axes[0, 0].legend()
        fig.suptitle("Static vs SUMO, same window and seed")
        fig.tight_layout()
        path = self.figures / "twin_static_vs_sumo.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        return path

    def sumo_values(self, rows: pd.DataFrame) -> None:
        """The block's runs next to the same runs with the shipped (static-learned) table."""
        twin = in_block(self.table, "twin")
        keys = set(zip(rows["backend"], rows["variant"], rows["fleet"], rows["date"], rows["seed"], rows["start"]))
        same = np.array(
            [
                k in keys
                for k in zip(twin["backend"], twin["variant"], twin["fleet"], twin["date"], twin["seed"], twin["start"])
            ],
            dtype=bool,
        )
        shipped = twin[same & (twin["values"] == "shipped").to_numpy()]
        stats = mean_sd(pd.concat([rows, shipped]), ["backend", "variant", "fleet", "values"])
        self.add("## NM-RL on SUMO: values learned on SUMO vs the static-learned table", "")
        self.add(
            "`shipped` is the static-learned 14-day table; the other table's `manifest.json` names its learning runs (backend, days, fleet).",
            "",
        )
        self.add(stats_table(stats, ["backend", "variant", "fleet", "values"]), "")

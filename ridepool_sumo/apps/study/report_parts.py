"""What every section of a study report uses: labels, the KPI panels, formatting and figures."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from ridepool_sumo.apps.study.collect import COMMITTED_TABLE, STALE  # noqa: E402

LABELS = {
    "myopic": "Myopic",
    "nm-beta": "NM-beta",
    "nm-rl": "NM-RL",
    "nm-rl+rejection": "NM-RL R-B",
    "nm-rl+rl": "NM-RL R-RL",
}
MATCHING = ("myopic", "nm-beta", "nm-rl")
REBALANCING = ("nm-rl", "nm-rl+rejection", "nm-rl+rl")
# (column, heading, scale to display units, format)
SHOWN = (
    ("service_rate", "service [%]", 100.0, "{:.2f}"),
    ("mean_wait_s", "wait [min]", 1 / 60, "{:.2f}"),
    ("mean_in_vehicle_s", "in-vehicle [min]", 1 / 60, "{:.2f}"),
    ("vmt_per_passenger_min", "VMT / passenger [veh-min]", 1.0, "{:.2f}"),
    ("relocation_vehicle_minutes", "relocation [veh-min]", 1.0, "{:,.0f}"),
)
PANELS = SHOWN[:4]


def label(variant: str) -> str:
    return LABELS.get(variant, variant)


def in_block(table: pd.DataFrame, *blocks: str) -> pd.DataFrame:
    """Finished runs of any of ``blocks``."""
    ok = table[table["status"] == "ok"]
    return ok[ok["blocks"].str.split(";").apply(lambda b: any(x in b for x in blocks))]


def mean_sd(rows: pd.DataFrame, by: list[str]) -> pd.DataFrame:
    """Mean, sd and count of every shown KPI per group (sd over the group's runs, ddof 1)."""
    cols = [c for c, *_ in SHOWN]
    g = rows.groupby(by)[cols]
    out = g.mean().add_suffix("_mean").join(g.std(ddof=1).add_suffix("_sd")).join(g.size().rename("n"))
    return out.reset_index()


def change_pct(new: float, base: float) -> float:
    return (new - base) / base * 100.0 if base else float("nan")


def trip_change(new: float, base: float) -> str:
    """``new`` against ``base`` in words: "4.3 % longer (786 s vs 754 s)"."""
    change = change_pct(new, base)
    return f"{abs(change):.1f} % {'longer' if change >= 0 else 'shorter'} ({new:.0f} s vs {base:.0f} s)"


def fmt(value, spec: str = "{:.2f}") -> str:
    return "–" if value is None or (isinstance(value, float) and not np.isfinite(value)) else spec.format(value)


def kpi_cells(row: pd.Series) -> list[str]:
    cells = []
    for col, _, scale, spec in SHOWN:
        m, sd = row[f"{col}_mean"] * scale, row[f"{col}_sd"] * scale
        cells.append(fmt(m, spec) + ("" if not np.isfinite(sd) else " ± " + fmt(sd, spec)))
    return cells


def stats_table(stats: pd.DataFrame, keys: list[str]) -> str:
    rows = [
        [label(r[k]) if k == "variant" else r[k] for k in keys] + kpi_cells(r) + [int(r["n"])]
        for _, r in stats.iterrows()
    ]
    return pd.DataFrame(rows, columns=keys + [h for _, h, *_ in SHOWN] + ["runs"]).to_markdown(
        index=False, disable_numparse=True
    )


def plot_panels(stats: pd.DataFrame, variants: tuple[str, ...], path: Path, title: str) -> Path:
    """The paper's four panels: KPI vs fleet size, a line per policy, error bars = sd over days."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 7.5))
    for ax, (col, heading, scale, _) in zip(axes.flat, PANELS):
        for variant in variants:
            s = stats[stats["variant"] == variant].sort_values("fleet")
            if len(s):
                ax.errorbar(
                    s["fleet"],
                    s[f"{col}_mean"] * scale,
                    yerr=s[f"{col}_sd"].fillna(0) * scale,
                    marker="o",
                    capsize=3,
                    label=label(variant),
                )
        ax.set_xlabel("fleet size [vehicles]")
        ax.set_ylabel(heading)
        ax.grid(alpha=0.3)
    if axes.flat[0].get_legend_handles_labels()[0]:  # a study with no finished run has no lines
        axes.flat[0].legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def stale_note(table: pd.DataFrame) -> str:
    """How many rows are runs of older code (kept in the table, not in the numbers)."""
    n = int((table["status"] == STALE).sum())
    return f", {n} stale (runs of older code, kept in `comparison.csv` until run again)" if n else ""


def committed_note(ok: pd.DataFrame) -> str:
    n = int((ok["source"] == COMMITTED_TABLE).sum()) if "source" in ok else 0
    return (
        f" ({n} of the finished from the committed `comparison.csv`: their run folders are not on this machine)"
        if n
        else ""
    )

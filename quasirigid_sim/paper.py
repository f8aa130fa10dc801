"""The source's five cases (its Fig. 2): figure, table and the claim check.

Claim of the source: with d = 0 the intermediate axis keeps flipping whatever
γ is; with d > 0 the body relaxes to spinning about e₁ ∥ S whatever γ is.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

import numpy as np

from .core.config import load_config, preset_path
from .core.run import RunResult, simulate

CASES = (
    ("a", "case_a", "Euler (rigid)"),
    ("b", "case_b", "d = 0, γ = 0"),
    ("c", "case_c", "d = 0, γ = 0.05"),
    ("d", "case_d", "d = 0.1, γ = 0"),
    ("e", "case_e", "d = 0.1, γ = 0.05"),
)
AXIS_COLOURS = ("tab:red", "tab:green", "tab:blue")


@dataclasses.dataclass
class CaseResult:
    """One case of Fig. 2 with its verdict against the source's claim."""

    label: str
    title: str
    result: RunResult
    expected: str

    @property
    def verdict(self) -> str:
        """What the simulation did."""
        return self.result.summary().verdict

    @property
    def agrees(self) -> bool:
        """Whether it did what the source claims."""
        return self.verdict == self.expected


def run_cases(t_end: float | None = None) -> list[CaseResult]:
    """Simulate the five presets."""
    out = []
    for label, preset, title in CASES:
        params, _, run = load_config(preset_path(preset))
        horizon = float(t_end if t_end is not None else run.get("t_end", 300.0))
        result = simulate(params, horizon, float(run.get("dt_out", 0.05)))
        diffusive = not params.rigid and bool(np.any(params.d > 0))
        out.append(CaseResult(label, title, result, "relaxed" if diffusive else "flipping"))
    return out


def table_rows(cases: list[CaseResult]) -> list[dict[str, str]]:
    """Rows of the verdict table."""
    rows = []
    for case in cases:
        s = case.result.summary()
        rows.append({
            "case": case.label,
            "parameters": case.title,
            "verdict": s.verdict,
            "flips": str(s.flip_count),
            "first flip": f"{s.flip_times[0]:.2f}" if s.flip_times else "-",
            "relaxation time": f"{s.relaxation_time:.2f}" if s.relaxation_time is not None else "-",
            "final K_rot": f"{s.final_energies['K_rot']:.6f}",
            "source claims": case.expected,
            "agrees": "yes" if case.agrees else "NO",
        })
    return rows


def markdown_table(rows: list[dict[str, str]]) -> str:
    """A Markdown table with a one-line conclusion below it."""
    keys = list(rows[0])
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    lines += ["| " + " | ".join(r[k] for k in keys) + " |" for r in rows]
    bad = [r["case"] for r in rows if r["agrees"] != "yes"]
    if bad:
        lines.append(f"\nThe simulation DISAGREES with the source's claim in case(s) {', '.join(bad)}.")
    else:
        lines.append("\nThe source's claim holds in all five cases: d = 0 keeps flipping "
                     "whatever γ is; d > 0 relaxes to the major axis whatever γ is.")
    return "\n".join(lines)


def plot_cases(cases: list[CaseResult], path: Path) -> None:
    """A figure laid out like the source's Fig. 2, one column per case."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(3.2 * len(cases), 13))
    grid = fig.add_gridspec(5, len(cases), height_ratios=[1.6, 1, 1, 1, 1], hspace=0.3, wspace=0.35)
    u, v = np.mgrid[0:2 * np.pi:13j, 0:np.pi:7j]
    for col, case in enumerate(cases):
        traj = case.result.trajectory
        axes = traj.principal_axes
        ax3 = fig.add_subplot(grid[0, col], projection="3d")
        ax3.plot_wireframe(np.cos(u) * np.sin(v), np.sin(u) * np.sin(v), np.cos(v),
                           color="0.9", linewidth=0.25)
        for a in range(3):
            ax3.plot(*axes[:, a, :].T, color=AXIS_COLOURS[a], linewidth=0.6)
        ax3.set_box_aspect((1, 1, 1))
        ax3.set_axis_off()
        ax3.set_title(f"({case.label}) {case.title}\n{case.verdict}", fontsize=10)
        for a in range(3):
            ax = fig.add_subplot(grid[1 + a, col])
            ax.set_facecolor(matplotlib.colors.to_rgba(AXIS_COLOURS[a], 0.07))
            for comp, style in zip(range(3), ("-", "--", ":"), strict=False):
                ax.plot(traj.t, axes[:, a, comp], style, color=AXIS_COLOURS[a], linewidth=0.7,
                        label="xyz"[comp])
            ax.set_ylim(-1.05, 1.05)
            if col == 0:
                ax.set_ylabel(f"e{a + 1} components", fontsize=8)
            if col == 0 and a == 0:
                ax.legend(fontsize=7, loc="lower left", ncol=3)
        ax = fig.add_subplot(grid[4, col])
        ax.plot(traj.t, traj.rotational_energy, color="k", linewidth=0.8, label="K_rot")
        ax.ticklabel_format(useOffset=False, axis="y")
        low, high = traj.rotational_energy.min(), traj.rotational_energy.max()
        pad = max(0.05 * (high - low), 1e-3 * abs(high))
        ax.set_ylim(low - pad, high + pad)
        ax.set_xlabel("t")
        twin = ax.twinx()
        twin.plot(traj.t, traj.dilational_energy, color="tab:purple", linewidth=0.6, label="K_dil")
        twin.set_ylim(bottom=0.0, top=max(1.05 * traj.dilational_energy.max(), 1e-3))
        twin.tick_params(axis="y", colors="tab:purple", labelsize=7)
        ax.tick_params(axis="y", labelsize=7)
        if col == 0:
            ax.set_ylabel("K_rot (black)", fontsize=8)
        if col == len(cases) - 1:
            twin.set_ylabel("K_dil (purple)", fontsize=8, color="tab:purple")
    fig.savefig(path, dpi=90, bbox_inches="tight")
    plt.close(fig)


def run_paper(out: Path, t_end: float | None = None) -> str:
    """Run the five cases; write fig2.png, cases.md, cases.csv; return the table."""
    out.mkdir(parents=True, exist_ok=True)
    cases = run_cases(t_end)
    rows = table_rows(cases)
    text = markdown_table(rows)
    (out / "cases.md").write_text(text + "\n")
    with open(out / "cases.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    plot_cases(cases, out / "fig2.png")
    return text + f"\n\nwrote {out / 'fig2.png'}, {out / 'cases.md'}, {out / 'cases.csv'}"

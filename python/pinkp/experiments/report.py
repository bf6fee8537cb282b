"""``report.md`` from ``results.json`` alone (``python -m pinkp.experiments --report DIR``
rewrites it): the paper's tables, one per task and metric, t = 1/30/60, the best value of a
column in bold; where PINKP is not best, said plainly; the physics ablation's link-space
errors; the no-straw-men check of every learned baseline against holding the last state;
parameter counts, training time and inference time per model; the figures."""

from __future__ import annotations

from pinkp.evaluate import BUFFERS, STEPS
from pinkp.experiments.models import MODELS

#: metric -> (heading, unit)
METRICS = {
    "pMAE": ("joint position MAE", "deg"),
    "vMAE": ("joint velocity MAE", "deg/s"),
    "pRMSE": ("link position RMSE", "m"),
    "oRMSE": ("link orientation RMSE", "deg"),
    "vRMSE_lin": ("link linear velocity RMSE", "m/s"),
    "vRMSE_ang": ("link angular velocity RMSE", "deg/s"),
}

#: The learned baselines that must beat holding the last state by this share at t = 30.
STRAW_MAN_BAR = 0.30
BASELINES = ("lstm", "tcn", "tip")


def _fmt(value: float) -> str:
    return f"{value:.3f}" if abs(value) < 10 else f"{value:.1f}"


def metric_table(methods: dict[str, dict], metric: str) -> list[str]:
    """Rows: methods; columns: t = 1/30/60; the smallest value of each column bold."""
    keys = [str(t) for t in STEPS]
    rows = {m: v[metric] for m, v in methods.items() if metric in v}
    best = {k: min(r[k] for r in rows.values()) for k in keys}
    lines = ["| method | " + " | ".join(f"t = {k}" for k in keys) + " |", "|---|---|---|---|"]
    for method, values in rows.items():
        cells = [
            f"**{_fmt(values[k])}**" if values[k] == best[k] else _fmt(values[k]) for k in keys
        ]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines


def not_best(results: dict) -> list[str]:
    """The cells (task, metric, step) in which PINKP (truth buffer) is not the best method,
    with the method that is."""
    out = []
    for task, methods in results["tasks"].items():
        if "pinkp" not in methods:
            continue
        for metric in METRICS:
            for k in (str(t) for t in STEPS):
                values = {m: v[metric][k] for m, v in methods.items() if metric in v}
                if metric not in methods["pinkp"]:
                    continue
                winner = min(values, key=values.get)
                if winner != "pinkp":
                    out.append(
                        f"{task}, {metric} at t = {k}: {winner} {_fmt(values[winner])} vs "
                        f"PINKP {_fmt(values['pinkp'])}"
                    )
    return out


def straw_men(results: dict) -> list[str]:
    """Every learned baseline's pMAE at t = 30 against hold, per task, with the bar."""
    present = [b for b in BASELINES if b in next(iter(results["tasks"].values()))]
    lines = [
        "| task | hold | " + " | ".join(present) + " |",
        "|---|---|" + "---|" * len(present),
    ]
    for task, methods in results["tasks"].items():
        hold = methods["hold"]["pMAE"]["30"]
        cells = []
        for b in present:
            change = methods[b]["pMAE"]["30"] / hold - 1
            mark = "" if change <= -STRAW_MAN_BAR else " (bar missed)"
            cells.append(f"{methods[b]['pMAE']['30']:.2f} ({100 * change:+.0f} %){mark}")
        lines.append(f"| {task} | {hold:.2f} | " + " | ".join(cells) + " |")
    return lines


def physics_ablation(results: dict) -> list[str]:
    """PINKP vs PINKP without physics terms: pRMSE and vRMSE at t = 1/30/60 per task."""
    keys = [str(t) for t in STEPS]
    cols = [(metric, k) for metric in ("pRMSE", "vRMSE_lin", "vRMSE_ang") for k in keys]
    lines = [
        "| task | method | " + " | ".join(f"{m} t={k}" for m, k in cols) + " |",
        "|---|---|" + "---|" * len(cols),
    ]
    for task, methods in results["tasks"].items():
        for method in ("pinkp", "pinkp_no_physics", "pinkp_fk_only", "pinkp_dk_only"):
            if method in methods and "pRMSE" in methods[method]:
                cells = [_fmt(methods[method][m][k]) for m, k in cols]
                lines.append(f"| {task} | {method} | " + " | ".join(cells) + " |")
    return lines


#: The paper's physics ablation without the buffer: its models, and the link metrics of its
#: table (of the lower legs, the physics links of side stepping).
NO_BUFFER_ABLATION = (
    "pinkp_no_buffer",
    "pinkp_no_buffer_no_physics",
    "pinkp_no_buffer_fk_only",
    "pinkp_no_buffer_dk_only",
)
ABLATION_METRICS = ("pRMSE", "oRMSE", "vRMSE_lin", "vRMSE_ang")


def physics_ablation_without_buffer(results: dict, task: str = "side_stepping") -> list[str]:
    """The paper's physics ablation, run as the paper ran it: the four loss settings without
    the buffer, link errors of the lower legs on ``task`` at t = 1/30/60."""
    methods = results["tasks"].get(task, {})
    present = [m for m in NO_BUFFER_ABLATION if m in methods]
    if not present:
        return ["(not run: the models " + ", ".join(NO_BUFFER_ABLATION) + ")"]
    cols = [(metric, str(t)) for metric in ABLATION_METRICS for t in STEPS]
    lines = [
        "| model | " + " | ".join(f"{m} t={k}" for m, k in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for method in present:
        cells = [_fmt(methods[method][m][k]) for m, k in cols]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    return lines


def buffer_ablation(results: dict) -> list[str]:
    """The paper's buffer ablation: per task, pMAE (deg) at t = 1 and t = 30 of the network
    without a buffer, with the CLIK buffer and with PINKP's refined buffer, all in closed loop
    from the IMUs alone, beside holding the refined loop's own estimate."""
    columns = {
        "pinkp_no_buffer": "no buffer",
        "pinkp_clik_buffer_clik": "CLIK buffer",
        "pinkp_refined": "refined buffer (PINKP)",
        "pinkp_refined_own_hold": "PINKP's own estimate held",
    }
    first = next(iter(results["tasks"].values()))
    present = {m: h for m, h in columns.items() if m in first}
    if len(present) < 2:
        return ["(not run: the models pinkp, pinkp_no_buffer and pinkp_clik_buffer)"]
    heads = [f"{h} t={t}" for t in ("1", "30") for h in present.values()]
    lines = ["| task | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for task, methods in results["tasks"].items():
        cells = []
        for t in ("1", "30"):
            row = [methods[m]["pMAE"][t] for m in present]
            best = min(row[:3]) if len(row) > 3 else min(row)
            cells += [f"**{v:.2f}**" if v == best else f"{v:.2f}" for v in row]
        lines.append(f"| {task.replace('_', ' ')} | " + " | ".join(cells) + " |")
    return lines


def models_table(results: dict) -> list[str]:
    lines = [
        "| model | parameters | epochs (best) | minutes (train + eval) | inference, torch (µs) "
        "| inference, packed Rust float16 (µs) |",
        "|---|---|---|---|---|---|",
    ]
    for method, params in results["params"].items():
        us = results["inference_us"][method]
        packed = f"{us['packed']:.0f}" if "packed" in us else "–"
        lines.append(
            f"| {method} | {params / 1e6:.2f} M | {results['epochs'][method]} "
            f"({results['best_epoch'][method]}) | "
            f"{results['minutes_per_model'][method]:.1f} | {us['torch']:.0f} | {packed} |"
        )
    return lines


def _at30_table(tasks: dict, methods: list[str], heads: list[str]) -> list[str]:
    """pMAE at t = 30 per task (rows) and method (columns), the best of a row bold."""
    lines = ["| task | " + " | ".join(heads) + " |", "|---|" + "---|" * len(heads)]
    for task, values in tasks.items():
        row = [values[m]["pMAE"]["30"] for m in methods]
        cells = [f"**{v:.2f}**" if v == min(row) else f"{v:.2f}" for v in row]
        lines.append(f"| {task.replace('_', ' ')} | " + " | ".join(cells) + " |")
    return lines


def summary_table(results: dict) -> str:
    """The results tables (docs/results.md): pMAE at t = 30 (deg) per task of every model with
    the true buffer and of the PINKP networks in closed loop, and the preset's time."""
    tasks = results["tasks"]
    first = next(iter(tasks.values()))
    loops = {f"{m}_{mode}" for m in MODELS for mode in BUFFERS[1:]}
    truth = [m for m in first if m in MODELS or m in ("hold", "constant_velocity")]
    loop = [m for m in first if m in loops]
    missed = len(not_best(results))
    lines = [
        "True buffer:",
        "",
        *_at30_table(tasks, truth, [m.replace("_", " ") for m in truth]),
        "",
        "Closed loop (the buffer fed with the network's own first steps, raw or refined, or "
        "CLIK's):",
        "",
        *_at30_table(tasks, loop, [m.replace("pinkp_", "").replace("_", " ") for m in loop]),
        "",
        *_ablations(results),
        f"Preset `{results['preset']}`: {results['minutes']:.1f} minutes for all "
        f"{len(results['params'])} models (training and evaluation, this 2-core machine); "
        f"PINKP is not best in {missed} of the report's cells (task x metric x step; the report "
        "lists them). Written by `python -m pinkp.experiments ... --markdown docs/results.md`.",
    ]
    return "\n".join(lines)


def _ablations(results: dict) -> list[str]:
    """The paper's two ablations for the summary, where their models ran."""
    first = next(iter(results["tasks"].values()))
    lines = []
    if "pinkp_no_buffer" in first and "pinkp_clik_buffer_clik" in first:
        lines += ["Buffers in closed loop, IMU inputs only (pMAE, deg):", ""]
        lines += [*buffer_ablation(results), ""]
    if any(m in first for m in NO_BUFFER_ABLATION[1:]):
        lines += [
            "Physics terms without the buffer, the lower legs on side stepping (m, deg, m/s, "
            "deg/s):",
            "",
            *physics_ablation_without_buffer(results),
            "",
        ]
    return lines


def write_report(results: dict) -> str:
    """The whole report, Markdown."""
    lines = [
        f"# PINKP experiments — preset `{results['preset']}`",
        "",
        f"{results['windows']} test windows (test subjects only), {results['minutes']:.1f} "
        "minutes in all (training and evaluation, summed over the models). Joint errors over "
        "the lower-body joints for locomotion tasks and all predicted joints for whole-body "
        "tasks; link errors over the physics links (lower legs; plus forearms for whole-body "
        "tasks), from forward/differential kinematics of the predicted joints with the true "
        "base. `_predicted` / `_refined` / `_refined_paper`: closed loop, the buffer fed with "
        "the network's own first steps, raw, refined against the IMUs' angular velocities and "
        "orientations, or against the angular velocities alone (the paper's); `_clik`: the "
        "buffer of closed-loop inverse kinematics on the IMUs; `_own_hold`: the loop's own "
        "current estimate held. Lower is better; the best value of each column is bold.",
        "",
        "## Models",
        "",
        *models_table(results),
        "",
        "Inference: one forward pass at batch 1 on one thread (median).",
        "",
        "## Figures",
        "",
        "![error vs prediction step](figures/error_vs_step.png)",
        "",
        "![buffer ablation](figures/buffer_ablation.png)",
        "",
        "## Where PINKP is not best",
        "",
    ]
    cells = not_best(results)
    lines += [f"- {c}" for c in cells] or ["PINKP is best in every cell."]
    lines += [
        "",
        f"## Learned baselines against hold (pMAE at t = 30, deg; bar: "
        f"{100 * STRAW_MAN_BAR:.0f} % better)",
        "",
        *straw_men(results),
        "",
        "## Physics terms: link-space errors with and without them",
        "",
        *physics_ablation(results),
        "",
        "## Physics terms without the buffer (the paper's ablation)",
        "",
        "The lower legs on side stepping, networks reading the IMUs alone (m, deg, m/s, deg/s):",
        "",
        *physics_ablation_without_buffer(results),
        "",
        "## Buffers in the closed loop (the paper's buffer ablation)",
        "",
        "pMAE (deg), IMU inputs only; the best of the three buffers bold:",
        "",
        *buffer_ablation(results),
        "",
    ]
    for task, methods in results["tasks"].items():
        lines += [f"## {task}", "", f"![{task}](figures/{task}.png)", ""]
        for metric, (heading, unit) in METRICS.items():
            if any(metric in v for v in methods.values()):
                lines += [f"**{heading} ({metric}, {unit})**", "", *metric_table(methods, metric)]
                lines.append("")
    return "\n".join(lines)

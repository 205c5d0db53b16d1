"""Markdown tables of the report: the paper's layout, motion skill, the scale diagnostic; number formats."""
from __future__ import annotations

import math

from .rows import LABELS
from .sequences import TEST_SEQS


def as_float(x) -> float:
    """``x`` as a float, None as NaN (JSON has no NaN)."""
    return float("nan") if x is None else float(x)


def error_cell(m: dict | None, t_fmt: str, r_fmt: str) -> str:
    """``t_err / r_err`` of ``m`` (`advo.pipeline.stages.evaluate` keys), "-" where missing or NaN."""
    if not m:
        return "-"
    t, r = as_float(m.get("t_err_pct")), as_float(m.get("r_err_deg_per_m"))
    if not (math.isfinite(t) and math.isfinite(r)):
        return "-"
    return f"{format(t, t_fmt)} / {format(r, r_fmt)}"


def format_table(methods: dict[str, dict], seqs=TEST_SEQS, exact: bool = False) -> str:
    """Markdown table in the paper's layout: one row per method, cells ``t_err [%] / r_err [deg/m]`` for
    each sequence, avg and std. ``methods``: label -> `advo.pipeline.stages.evaluate.method_json` schema; missing or
    NaN values (e.g. a sequence shorter than 100 m) print as "-". ``exact``: numbers as given (``g``)."""
    lines = ["| method | " + " | ".join(seqs) + " | avg | std |", "|---|" + "---|" * (len(seqs) + 2)]
    for label, m in methods.items():
        seq_fmt, std_fmt = ("g", "g") if exact else (".2f", ".3f")
        r_fmt = "g" if exact else ".4f"
        cells = [error_cell((m.get("sequences") or {}).get(s), seq_fmt, r_fmt) for s in seqs]
        cells += [error_cell(m.get("avg"), seq_fmt, r_fmt), error_cell(m.get("std"), std_fmt, r_fmt)]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_skill(skills: dict) -> list[str]:
    """`motion_skills` as markdown lines: test / train skill per row that has test runs."""
    md = ["| method | forward skill (test / train) | yaw skill (test / train) | yaw correlation (test / train) | "
          "mean forward step, predicted / true (test) |", "|---|---|---|---|---|"]
    for key, entry in skills["rows"].items():
        te, tr = entry.get("test"), entry.get("train")
        if not te:
            continue
        pair = lambda k, f: f"{te[k]:{f}}" + (f" / {tr[k]:{f}}" if tr else "")
        md.append(f"| {LABELS[key]} | {pair('forward_skill', '.2f')} | {pair('yaw_skill', '.2f')} | "
                  f"{pair('yaw_correlation', '.2f')} | {te['forward_mean_pred']:.3f} / {te['forward_mean_gt']:.3f} m |")
    return md


def format_scaled(scaled: dict, seqs) -> list[str]:
    """`evaluate_scaled` as markdown lines: t_err per sequence and avg, and each sequence's scale factor."""
    md = ["| method | " + " | ".join(seqs) + " | avg | scale factor " + " / ".join(seqs) + " |",
          "|---|" + "---|" * (len(seqs) + 2)]
    for key, m in scaled["methods"].items():
        t = lambda d: "-" if not d or not math.isfinite(as_float(d.get("t_err_pct"))) else f"{d['t_err_pct']:.2f}"
        cells = [t((m.get("sequences") or {}).get(s)) for s in seqs] + [t(m.get("avg"))]
        md.append(f"| {LABELS[key]} | " + " | ".join(cells) + " | "
                  + " / ".join(f"{scaled['factors'][key][s]:.3f}" for s in seqs) + " |")
    return md


def format_g(x) -> str:
    """4 significant digits, "-" for None."""
    return "-" if x is None else f"{x:.4g}"


def format_seconds(seconds: float | None) -> str:
    """Seconds, or minutes from 90 s on; "-" for None."""
    if seconds is None:
        return "-"
    return f"{seconds / 60:.1f} min" if seconds >= 90 else f"{seconds:.1f} s"

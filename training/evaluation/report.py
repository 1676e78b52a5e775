"""The text of ``cmg-gym benchmark``: ``BENCHMARK.md`` and the printed summary.

From a result dict of :func:`training.evaluation.benchmark.benchmark`: the policy x level table of
each family, where each policy breaks, the findings (sentences written from the numbers),
the families and policies, and the protocol an outside method follows to be placed on
the same maps.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from baselines.campaign import DEFAULT_CHUNK_EPISODES
from baselines.families import TUNED_GAINS
from training.evaluation.results import (
    CLASSICAL_ENV_ID,
    DEFAULT_EPISODES,
    DEFAULT_SEED,
    result_index,
    win_bars,
)


def _agile_limits_text() -> list[str]:
    """Whether each agile level is physically possible: the minimum-time planner's
    shipped limits (:func:`baselines.min_time.agile_limits`)."""
    from baselines.min_time import agile_limits, limits_markdown

    return [
        "## The agile family's physical limits",
        "",
        "Whether a level asks for the impossible: the least time of the paper's slew with "
        "this cluster and its gimbal-rate limit for a singularity margin `m >= m_min` "
        "(and from the yaw-offset extremes), and, at each agile level's maneuver time, the "
        "best margin any plan keeps (`baselines.min_time`: direct multiple shooting with "
        "CasADi and IPOPT, the dynamics of Eqs. 12 and 14, warm-started from the paper's "
        "plan; every plan replayed in the env). The `min_time` policy tracks the level's "
        "max-margin plan with the Eq. (18) law and Eq. (19) null motion.",
        "",
        limits_markdown(agile_limits()).rstrip("\n"),
    ]


def _num(value: Any, digits: int = 2) -> str:
    if value is None:
        return "-"
    v = float(value)
    if v != 0 and (abs(v) < 10**-digits or abs(v) >= 1e4):
        return f"{v:.{digits - 1}e}"
    return f"{v:.{digits}g}" if abs(v) < 1 else f"{v:.{digits + 1}g}"


def _level(value: float | None) -> str:
    return "-" if value is None else f"{value:g}"


def _cell(entry: dict[str, Any] | None) -> str:
    if entry is None:
        return ""
    if entry["status"] != "ok":
        return "raised"
    return f"{100 * entry['success_rate']:.0f}% / {_num(entry['min_singularity_measure_min'])}"


def family_table(report: dict[str, Any], family: str) -> str:
    """Policy x level of one family: success rate / min m (over episodes), as markdown."""
    index = result_index(report)
    info = report["families"][family]
    levels = [float(x) for x in info["levels"]]
    head = "| policy | " + " | ".join(f"{info['parameter']} = {lv:g}" for lv in levels) + " |"
    lines = [head, "|" + "---|" * (len(levels) + 1)]
    for name, pol in report["policies"].items():
        if family in pol.get("excluded_families", {}):
            lines.append(f"| {name} | " + " | ".join("not run" for _ in levels) + " |")
        elif any((name, family, lv) in index for lv in levels):
            cells = [_cell(index.get((name, family, lv))) for lv in levels]
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _breaks_cell(report: dict[str, Any], name: str, family: str) -> str:
    b = report["where_it_breaks"]["by_policy"][name].get(family)
    if b is not None:
        return f"{_level(b['below_100_level'])} / {_level(b['below_50_level'])}"
    return "not run" if family in report["policies"][name].get("excluded_families", {}) else ""


def breaks_table(report: dict[str, Any]) -> str:
    """Policy x family: the first level below 100% and below 50% success, as markdown."""
    fams = list(report["families"])
    lines = ["| policy | " + " | ".join(fams) + " |", "|" + "---|" * (len(fams) + 1)]
    for name in report["policies"]:
        cells = [_breaks_cell(report, name, fam) for fam in fams]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def summary_text(report: dict[str, Any]) -> str:
    """The human summary: where each policy breaks, per family, and each policy's wall time."""
    fams = list(report["families"])
    width = max(len(n) for n in report["policies"])
    cols = [max(len(f), 11) for f in fams]
    lines = [
        "first level below 100% / below 50% success ('-': never), per family:",
        " " * width
        + "  "
        + "  ".join(f.ljust(c) for f, c in zip(fams, cols, strict=True))
        + "  wall (s)",
    ]
    for name, pol in report["policies"].items():
        cells = [_breaks_cell(report, name, f).ljust(c) for f, c in zip(fams, cols, strict=True)]

        lines.append(f"{name.ljust(width)}  " + "  ".join(cells) + f"  {pol['wall_time_s']:.1f}")
    every = report["where_it_breaks"]["every_classical_fails"]
    lines.append(
        "every classical policy fails some episodes in: "
        + (", ".join(e["family"] for e in every) if every else "no family")
    )
    unsolved = report["where_it_breaks"]["no_success_levels"]
    lines.append(
        "no policy succeeds in any episode at: "
        + (", ".join(f"{u['family']} {u['level']:g}" for u in unsolved) if unsolved else "-")
    )
    wins = report["agent_wins"]["wins"]
    lines.append(
        "a non-classical policy beats every classical one at equal or better pointing and margin: "
        + (
            ", ".join(f"{w['policy']} on {w['family']} {w['level']:g}" for w in wins)
            if wins
            else "nowhere"
        )
    )
    lines.append(f"total wall time {report['wall_time_s']:.0f} s")
    return "\n".join(lines)


def _grouped(
    names: list[str], by: dict[str, Any], family: str, key: str, levels: list[float]
) -> str:
    """``"1 (a, b), 3 (c)"``: the policies grouped by their ``key`` level, easiest first."""
    groups: dict[float, list[str]] = {}
    for n in names:
        lv = by[n][family][key]
        if lv is not None:
            groups.setdefault(float(lv), []).append(n)
    order = [float(x) for x in levels]
    return ", ".join(f"{lv:g} ({', '.join(groups[lv])})" for lv in sorted(groups, key=order.index))


def _win_text(w: dict[str, Any]) -> str:
    settle = w.get("settling_time_s_median")
    rival = w.get("best_classical_settling_time_s_median")
    text = (
        f"`{w['policy']}` on {w['family']} {w['level']:g} ({100 * w['success_rate']:.0f}% "
        f"against at most {100 * w['best_classical_success_rate']:.0f}% for a classical policy"
    )
    if settle is not None:
        text += f"; median settling time {settle:.0f} s"
        if rival is not None:
            text += f", `{w['best_classical']}` in {rival:.0f} s"
    for key, what, unit in (
        ("final_gimbal_drift_deg_median", "gimbal drift", " deg"),
        ("gimbal_effort_rad2_per_s_mean", "effort", " rad^2/s"),
    ):
        span = w.get(f"classical_{key}_range")
        if w.get(key) is not None and span is not None:
            text += f"; {what} {_num(w[key])}{unit} against {_num(span[0])}-{_num(span[1])}{unit}"
    return text + ")"


def _family_clause(names: list[str], by: dict[str, Any], family: str, levels: list[float]) -> str:
    holds = [n for n in names if by[n][family]["below_100_level"] is None]
    if len(holds) == len(names):
        return "100% at every level"
    text = "below 100% first at " + _grouped(names, by, family, "below_100_level", levels)
    below_50 = _grouped(names, by, family, "below_50_level", levels)
    if below_50:
        text += ", below 50% first at " + below_50
    if holds:
        text += ", 100% at every level: " + ", ".join(holds)
    return text


def _findings(report: dict[str, Any]) -> list[str]:
    """Headline sentences of the report, from the numbers."""
    by = report["where_it_breaks"]["by_policy"]
    policies = report["policies"]
    classical = [n for n, p in policies.items() if p["kind"] == "classical"]
    families = report["families"]
    nominal_fail = [
        n
        for n in policies
        if by[n]
        and all(b["below_100_level"] == float(families[f]["levels"][0]) for f, b in by[n].items())
    ]
    lines = []
    if nominal_fail:
        lines.append(
            "- " + ", ".join(f"`{n}`" for n in nominal_fail) + " already fail the nominal "
            "task (level 0) of every family; they are left out of the lines below."
        )
    others = [n for n, p in policies.items() if p["kind"] != "classical" and n not in nominal_fail]
    for fam, info in families.items():
        parts = []
        for label, group in (("classical", classical), ("agents", others)):
            ran = [n for n in group if fam in by[n]]
            if ran:
                parts.append(f"{label}: " + _family_clause(ran, by, fam, info["levels"]))
        text = f"- **{fam}** ({info['parameter']}): " + "; ".join(parts)
        raised = [n for n in policies if fam in by[n] and by[n][fam]["failed_levels"]]
        if raised:
            text += "; raised (counted as 0%): " + ", ".join(
                f"{n} at {', '.join(f'{lv:g}' for lv in by[n][fam]['failed_levels'])}"
                for n in raised
            )
        lines.append(text + ".")
    lines.append("")
    every = report["where_it_breaks"]["every_classical_fails"]
    if not classical:
        lines.append("No classical policy ran.")
    elif every:
        for e in every:
            together = e["first_level_all_below_100"]
            absent = [n for n in classical if n not in e["policies"]]
            lines.append(
                f"- Every classical policy fails a fraction of the episodes on **{e['family']}**"
                + (f" (of those run on it; not run: {', '.join(absent)})" if absent else "")
                + (
                    f", all of them at one level first at {together:g}"
                    if together is not None
                    else " (at different levels, never all at one level)"
                )
                + "."
            )
    else:
        lines.append(
            "No family makes every classical policy fail: on each, at least one of them "
            "succeeds in every episode of every level."
        )
    unsolved = report["where_it_breaks"]["no_success_levels"]
    if unsolved:
        lines += [
            "",
            "No policy succeeds in a single episode at: "
            + ", ".join(f"{u['family']} {u['level']:g}" for u in unsolved)
            + ".",
        ]
    lines.append("")
    wins = report["agent_wins"]

    others = [n for n, p in policies.items() if p["kind"] != "classical"]
    if not others:
        lines.append("No agent ran.")
    elif wins["wins"]:
        lines.append(
            "A non-classical policy beats every classical one (higher success, median final "
            "error no larger, min m no smaller) at: "
            + "; ".join(_win_text(w) for w in wins["wins"])
            + "."
        )
    else:
        lines.append(
            "No agent (or other non-classical policy) beats every classical policy on any "
            "family level with a higher success rate at equal or better "
            "pointing (median final error) and margin (min m)."
        )
    if wins["success_only"]:
        lines.append("")
        lines.append(
            "Higher success than every classical policy, but worse pointing or margin than "
            "some: "
            + "; ".join(
                _win_text(w)[:-1]
                + f"; worse than {', '.join(f'`{c}`' for c in w['worse_pointing_or_margin_than'])})"
                for w in wins["success_only"]
            )
            + "."
        )
    return lines


def _tuned_text(family: str) -> str:
    if family == "agile":
        return "momentum budget 0.35 x 150 / T of capacity (at most 0.9)"
    gains = TUNED_GAINS.get(family, {})
    return ", ".join(f"{k} = {v:g}" for k, v in gains.items()) or "the paper's gains"


def _chunk_text(report: dict[str, Any]) -> str:
    """How the episodes of a level were batched, where it was not one batch."""
    size = report.get("chunk_episodes")
    if size is None or report["episodes"] <= size:
        return ""
    ran = "on Ray" if report.get("ray") else "in one process"
    return (
        f", evaluated in consecutive chunks of {size} episodes ({ran}; an agent's numbers "
        "depend on the chunk size, not on where the chunks ran)"
    )


def win_bars_text(report: dict[str, Any]) -> list[str]:
    """The section "What a win has to clear" (:func:`training.evaluation.results.win_bars`),
    with its trailing blank line; nothing where every level has a classical 100%."""
    bars = win_bars(report)
    if not bars:
        return []
    lines = [
        "## What a win has to clear",
        "",
        "At the levels where no classical policy succeeds in every episode, what a policy "
        "has to reach to beat every classical one there (the findings' rule): a higher "
        "success rate, a median final error no larger and a min m no smaller, each the best "
        "classical figure, with the policy that sets it (for the margin, that policy's own "
        "success rate beside it).",
        "",
        "| family | level | success above | median final error (deg) at most | min m at least |",
        "|---|---|---|---|---|",
    ]
    for b in bars:
        raised = f"; raised: {', '.join(b['raised'])}" if b["raised"] else ""
        by = b["success_by"] if b["success_above"] > 0 else "none succeeds"
        lines.append(
            f"| {b['family']} | {_level(b['level'])} | {100 * b['success_above']:.0f}% "
            f"({by}{raised}) | {_num(b['median_error_at_most'], 3)} "
            f"({b['median_error_by']}) | {_num(b['min_m_at_least'])} ({b['min_m_by']}, "
            f"{100 * b['min_m_by_success']:.0f}% success) |"
        )
    return [*lines, ""]


def report_text(
    report: dict[str, Any], figures: dict[str, str], json_link: str | None = None
) -> str:
    """``BENCHMARK.md``; ``figures``: family -> the PNG's path relative to the report."""
    n, seed = report["episodes"], report["seed"]
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    load = report["load_average_start"][0]
    policies = report["policies"]
    lines = [
        "# cmg-gym benchmark: where classical steering breaks",
        "",
        f"Produced by `{report['command']}` in {report['wall_time_s']:.0f} s ({when}; 1-min "
        f"load average {load:.1f} at the start on a 2-core machine)"
        + (f"; every number is in [`{json_link}`]({json_link})." if json_link else "."),
        "",
        f"{len(report['families'])} task families, each varying one difficulty from the "
        "nominal task (level 0, the "
        "first column). Every policy runs every level on the same held-out seeds: "
        f"{n} episodes per level, episode i seeded {seed} + i"
        + (" (`--quick`: the families' quick levels only)" if report["quick"] else "")
        + _chunk_text(report)
        + ". Each cell of the tables is `success rate / min m` (the smallest singularity "
        "measure over all episodes of the level); `raised`: the policy could not act on "
        "that level (its message is in the JSON) and counts as 0% success. With "
        f"{n} episodes a success rate is known to about +-{100 * np.sqrt(0.25 / n):.0f} "
        "points (one binomial sigma at 50%).",
        "",
        "## Findings",
        "",
        *_findings(report),
        "",
        "## Where each policy breaks",
        "",
        "The first level at which the success rate drops below 100% / below 50% ('-': "
        "never, within the levels run).",
        "",
        breaks_table(report),
        "",
        *win_bars_text(report),
        "## The families",
        "",
        "| family | what varies | difficulty | levels | scenario | `gsr_tuned` |",
        "|---|---|---|---|---|---|",
    ]
    for name, info in report["families"].items():
        base = ", ".join(f"{k} = {v}" for k, v in info["base_kwargs"].items())
        lines.append(
            f"| {name} | {info['description']} | {info['parameter']} | "
            f"{', '.join(f'{lv:g}' for lv in info['levels'])} | `{info['scenario']}`"
            + (f" ({base})" if base else "")
            + f" | {_tuned_text(name)} |"
        )
    if "agile" in report["families"]:
        lines += ["", *_agile_limits_text()]
    lines += [
        "",
        "## Policies",
        "",
        f"Classical policies act in `{CLASSICAL_ENV_ID}` (the numbers here do not depend on "
        "the env version) and know only the nominal model; on `agile` the reference "
        "controllers track the paper's slew re-planned (Eq. 8) for the maneuver time. No "
        "policy is told what a task feature draws: the classical laws steer all four gimbals "
        "even when one is stuck, except `pinv_fdi`, which detects a stuck gimbal from its "
        "observations and steers with the other three. Each agent acts in the env id it was "
        "trained in, at each level in the family's env (its own reward kwargs kept; the task "
        "features it was trained over are not carried over). The agents were trained on the "
        "nominal task, except `ppo_families_student_*`: the privileged teacher's students "
        "(`training/configs/ppo_families_student.yml`), trained over a mixture of the "
        "families' features by DAgger from a regulator that knows each episode's truth, "
        "acting on observations only (with their last four).",
        "",
        "| policy | kind | env | what | wall (s) |",
        "|---|---|---|---|---|",
    ]
    for name, p in policies.items():
        lines.append(
            f"| {name} | {p['kind']} | {p['env_id']} | {p['description']} | "
            f"{p['wall_time_s']:.1f} |"
        )
    excluded = [
        f"`{name}` is not run on {fam} by default: {why}."
        for name, p in policies.items()
        for fam, why in p.get("excluded_families", {}).items()
    ]
    if excluded:
        lines += ["", *(f"- {e}" for e in excluded)]
    for name, info in report["families"].items():
        what = info["description"][:1].upper() + info["description"][1:]
        lines += ["", f"## {name}", "", f"{what}.", "", family_table(report, name)]
        if name in figures:
            lines += ["", f"![{name}]({figures[name]})"]
    lines += ["", *protocol_text(report)]
    return "\n".join(lines) + "\n"


def protocol_text(report: dict[str, Any]) -> list[str]:
    """The protocol section: what a new method runs to be placed on these maps."""
    return [
        "## Protocol",
        "",
        "To place a new method on these maps, run it on exactly this grid:",
        "",
        f"- **Families and levels**: all {len(report['families'])} families of "
        "`baselines.families.FAMILIES`, every "
        "level of each (the table above; level 0 is the nominal task). Each level is "
        "`family.kwargs(level)` as env keyword arguments on `family.scenario`, with the "
        "per-episode reset options `family.options(level, episodes)` where the family has "
        "them (`yaw_offset`).",
        f"- **Seeds**: {DEFAULT_EPISODES} episodes per level, episode i reset with seed "
        f"{DEFAULT_SEED} + i (held out: trainings use small seeds), through "
        "`baselines.evaluation.evaluate` (the batched env; sub-env i seeded so is the single "
        "env seeded so), all episodes of a level in one batch (more than "
        f"{DEFAULT_CHUNK_EPISODES} in consecutive chunks of {DEFAULT_CHUNK_EPISODES}, "
        "`baselines.campaign`: a network's last bits depend on its batch).",
        "- **Success**: at the end of the episode (the horizon: 200 s, or T + 50 s on "
        "`agile`) the true pointing error is at most 1 deg and the true body rate at most "
        '1e-3 rad/s (`info["is_success"]`; under `sensing` the truth, not the measurement). '
        "An agent's own training tolerances are not used.",
        "- **Metrics** per level: success rate; final pointing error (deg), median and 95th "
        "percentile over episodes; min m, the smallest normalized singularity measure "
        "`det(Cn Cn^T)` over each episode (initial state included), its minimum and median "
        "over episodes; gimbal drift, `|wrap(sigma_end - sigma_0)|` (2-norm over the four "
        "gimbals, deg), median; effort, `sum |sigma_dot|^2 dt` of the applied rates "
        "(rad^2/s), mean; and the wall time. A method that raises on a level scores 0% there.",
        "- **One cell**: a classical policy on one level, as run here: `cmg-gym evaluate "
        "--policy NAME --family F --level I` (I the level's index, 0 the nominal one; the "
        "names of `baselines.registry`, `gsr_tuned` with that level's gains).",
        "- **Command**: a trained agent in the safe format (an agent directory with "
        "`agent.json`, e.g. from `cmg-gym train`): `cmg-gym benchmark --policy PATH` (it acts "
        "in the env id and env kwargs it records, the family's kwargs on top and without the "
        "task features it was trained over; "
        "`CMGSteering-v0` agents included). Any other controller: a Python object with "
        "SB3's `predict(observation, state=None, episode_start=None, deterministic=True)`, "
        'through `training.evaluation.benchmark.benchmark(policies=[PolicySpec(name, "custom", '
        "env_id, build)])` with `build(family, level, config) -> policy` (`config`: the "
        "env's config, nominal model).",
        "",
        "Report the JSON's `results` entries (one per policy, family and level) beside ours.",
    ]

"""The seed paper's three experiments in simulation, with its metrics, figures and a report.

E1: z(0) = 0.5 m, z_d = 0.65 m, 85 s: ABC with (wic) and without (woc) dead-zone compensation.
E2: z(0) = 0.5 m; z_d = 0.5, 0.65 (t >= 10 s), 0.85 (t >= 112 s), 0.55 (t >= 191 s); 267 s;
    ABC vs PID vs the ArduSub-style cascade (tuned, and with its stock gains); windows T1-T3.
E3: z_d = 0.65 m from initial errors 0.30, 0.13, -0.31, -0.16 m; 85 s; ABC wic.
E4: E2's set-point steps for 300 s while the plant changes under way (E4_SCENARIO): a buoyant
    payload released at 60 s (net buoyancy 1.0 N lower: see E4_BUOYANCY_STEP_N), thrust slopes sagging 30 % and the forward dead-zone
    edge drifting +3 µs from 60 s to 180 s; ABC vs PID vs the cascade; whole run and t >= 60 s.
Every run starts after a WARMUP_S depth hold at z(0) (docs/model.md, "Initial estimates").
"""
from __future__ import annotations

import csv
import math
import json
import sys
from pathlib import Path

from codegen.profile import Profile
from codegen.resources import host_dir

from .metrics import last_max_abs_error, window_metrics, in_deadzone_count
from .plant import PlantParams, Scenario
from .sim import simulate

WARMUP_S = 120.0
E1_SCHEDULE = [(0.0, 0.65)]
E2_SCHEDULE = [(0.0, 0.5), (10.0, 0.65), (112.0, 0.85), (191.0, 0.55)]
E2_WINDOWS = [(10.0, 93.0, 0.5), (112.0, 185.0, 0.65), (191.0, 267.0, 0.85)]  # (t0, t1, depth before)
E3_ERRORS = (0.30, 0.13, -0.31, -0.16)
PAPER_TABLES = host_dir() / "data" / "paper_tables.csv"
E4_SCHEDULE = E2_SCHEDULE
E4_DURATION_S = 300.0
E4_CHANGE_S = 60.0
E4_RELEASE_WINDOW = (60.0, 110.0)   # from the release to just before the next set-point step
#: times in run time (0 = end of the warm-up); host.sim.simulate shifts them by the warm-up.
#: The payload is a buoyant one (a float): releasing it changes the net buoyancy by 1.0 N *downward*.
#: Read as +1.0 N upward (a sinker released), the default plant would need 1.8 N + 0.2 N of forward
#: thrust where it has 1.53 N (0.95 N after the sag): every controller surfaces (docs/model.md, "E4").
E4_BUOYANCY_STEP_N = -1.0
#: E5 (not in the paper): a scheduled dive of steps and ramps, (t, depth[, ramp s]); 270 s from 0.5 m
E5_SCHEDULE = [(0.0, 0.5), (10.0, 1.5, 40.0), (80.0, 1.2), (120.0, 2.0), (170.0, 0.8, 30.0), (230.0, 0.5)]
E5_DURATION_S = 270.0
E4_SCENARIO = Scenario(t_drop=E4_CHANGE_S, buoyancy_step_n=E4_BUOYANCY_STEP_N, t_ramp0=E4_CHANGE_S, t_ramp1=180.0,
                       slope_sag=0.30, edge_drift_us=3.0)


def e4_metrics(r) -> dict:
    """E4's metrics of a run: "all" (0-300 s), "after_change" (t >= 60 s) and "release" (60-110 s,
    the hold at 0.65 m right after the payload drop, before the next set-point step); each with
    rmse_m and max_abs_error_m over the 2 Hz telemetry samples, as E2's windows."""
    from .metrics import telemetry_indices

    out = {}
    for key, (a, b) in (("all", (0.0, E4_DURATION_S)), ("after_change", (E4_CHANGE_S, E4_DURATION_S)),
                        ("release", E4_RELEASE_WINDOW)):
        m = window_metrics(r, a, b)
        idx = telemetry_indices(r.t, a, b)
        m["max_abs_error_m"] = float(abs(r.z_meas[idx] - r.z_d[idx]).max())
        out[key] = m
    return out


def _progress(label: str, i: int, n: int) -> None:
    sys.stderr.write(f"\r[{i}/{n}] {label:<40s}")
    sys.stderr.flush()


def run_all(profile: Profile, plant: PlantParams, controllers: dict[str, str] | None = None,
            warmup: float = WARMUP_S, quiet: bool = False, preview: bool = False, preview_controllers=None,
            schedule=None):
    """Run E1-E4; return (metrics dict, runs dict).

    `controllers` maps roles to controller names, e.g. {"abc": "abc", "abc-woc": "abc-woc",
    "pid": "pid", "ardusub": "ardusub"} (the C build substitutes its own names).
    `preview`: also E2 with the schedule known ahead ("E2_preview") and E5, the scheduled dive, both
    ways ("E5": not known, "E5_preview": known); the plan uses `plant` as the nominal model
    (host/preview.py); `preview_controllers` overrides roles for the known-ahead runs (controller
    objects built for host.preview.preview_profile).  `schedule` (host.preview changes, --schedule): one
    more experiment "S" (not known) / "S_preview" (known) from its first depth, to 60 s after its end.
    """
    c = {"abc": "abc", "abc-woc": "abc-woc", "pid": "pid", "ardusub": "ardusub", "ardusub-default": "ardusub-stock"}
    c.update(controllers or {})
    jobs = [("E1", "ABC_wic", c["abc"], 0.5, E1_SCHEDULE, 85.0),
            ("E1", "ABC_woc", c["abc-woc"], 0.5, E1_SCHEDULE, 85.0),
            ("E2", "ABC", c["abc"], 0.5, E2_SCHEDULE, 267.0),
            ("E2", "PID", c["pid"], 0.5, E2_SCHEDULE, 267.0),
            ("E2", "ArduSub", c["ardusub"], 0.5, E2_SCHEDULE, 267.0)]
    if c["ardusub-default"] is not None:
        jobs.append(("E2", "ArduSub_default", c["ardusub-default"], 0.5, E2_SCHEDULE, 267.0))
    for e0 in E3_ERRORS:
        jobs.append(("E3", f"{e0:.2f}", c["abc"], 0.65 + e0, E1_SCHEDULE, 85.0))
    for label in ("ABC", "PID", "ArduSub"):
        role = {"ABC": "abc", "PID": "pid", "ArduSub": "ardusub"}[label]
        jobs.append(("E4", label, c[role], 0.5, E4_SCHEDULE, E4_DURATION_S))
    metrics: dict = {"E1": {}, "E2": {}, "E3": {}, "E4": {}}
    runs: dict = {}
    for i, (exp, label, ctl, z0, sched, dur) in enumerate(jobs):
        if not quiet:
            _progress(f"{exp} {label}", i + 1, len(jobs))
        r = simulate(profile, plant, ctl, z0, sched, dur, warmup=warmup,
                     scenario=E4_SCENARIO if exp == "E4" else None)
        runs[(exp, label)] = r
        if exp == "E4":
            metrics["E4"][label] = e4_metrics(r)
        elif exp == "E1":
            m = window_metrics(r, 0.0, dur, z0)
            m["deadzone_samples"] = in_deadzone_count(r, profile.u_l, profile.u_r)
            metrics["E1"][label] = {"all": m, "last20s_max_abs_error_m": last_max_abs_error(r)}
        elif exp == "E2":
            metrics["E2"][label] = {f"T{k + 1}": window_metrics(r, a, b, f) for k, (a, b, f) in enumerate(E2_WINDOWS)}
            metrics["E2"][label]["all"] = window_metrics(r, 0.0, dur)
            metrics["E2"][label]["all"]["deadzone_samples"] = in_deadzone_count(r, profile.u_l, profile.u_r)
        else:
            m = window_metrics(r, 0.0, dur, z0)
            m["deadzone_samples"] = in_deadzone_count(r, profile.u_l, profile.u_r)
            metrics["E3"][label] = {"ABC_wic": {"all": m, "last20s_max_abs_error_m": last_max_abs_error(r)}}
    if preview:
        _run_preview(profile, plant, c, warmup, quiet, preview_controllers or {}, metrics, runs, schedule)
    if not quiet:
        sys.stderr.write("\n")
    return metrics, runs


def schedule_duration(changes) -> float:
    """A run for a schedule of one's own (--schedule): to the last change's end, then 60 s of hold."""
    last = changes[-1]
    return float(math.ceil(last.t + last.ramp + 60.0))


def e5_metrics(r, duration: float = E5_DURATION_S) -> dict:
    """E5's metrics (and a --schedule run's): the whole run ("all": RMSE, max |e| over the 2 Hz samples)."""
    from .metrics import telemetry_indices

    m = window_metrics(r, 0.0, duration)
    idx = telemetry_indices(r.t, 0.0, duration)
    m["max_abs_error_m"] = float(abs(r.z_meas[idx] - r.z_d[idx]).max())
    return {"all": m}


def _run_preview(profile, plant, c, warmup, quiet, pctl, metrics, runs, own=None) -> None:
    """E2 with its schedule known ahead, E5 (steps and ramps) both ways, and `own` (--schedule) both ways."""
    from . import preview as pv

    env = pv.envelope(profile, plant)
    pprof = pv.preview_profile(profile, env)
    e2, e5 = pv.from_pairs(E2_SCHEDULE), pv.from_pairs(E5_SCHEDULE)
    jobs = []
    for label, role in (("ABC", "abc"), ("PID", "pid"), ("ArduSub", "ardusub")):
        jobs.append(("E2_preview", label, pctl.get(role, c[role]), e2, 267.0, True))
        jobs.append(("E5", label, c[role], e5, E5_DURATION_S, False))
        jobs.append(("E5_preview", label, pctl.get(role, c[role]), e5, E5_DURATION_S, True))
        if own:
            jobs.append(("S", label, c[role], own, schedule_duration(own), False))
            jobs.append(("S_preview", label, pctl.get(role, c[role]), own, schedule_duration(own), True))
    for i, (exp, label, ctl, ch, dur, known) in enumerate(jobs):
        if not quiet:
            _progress(f"{exp} {label}", i + 1, len(jobs))
        z0 = ch[0].depth if exp.startswith("S") else 0.5
        pre = pv.make_preview(ch, profile, plant, z0, dur, known=known, env=env)
        r = simulate(pprof if known else profile, plant, ctl, z0, E2_SCHEDULE, dur, warmup=warmup, preview=pre)
        r.meta["plan_starts"] = pre.plan.starts if pre.plan else None
        runs[(exp, label)] = r
        if exp == "E2_preview":
            m2 = {f"T{k + 1}": window_metrics(r, a, b, f) for k, (a, b, f) in enumerate(E2_WINDOWS)}
            m2["all"] = window_metrics(r, 0.0, dur)
            metrics.setdefault(exp, {})[label] = m2
        else:
            metrics.setdefault(exp, {})[label] = e5_metrics(r, dur)


def read_paper_tables(path: Path = PAPER_TABLES) -> list[dict]:
    """The paper's Tables 1-2 (comment lines start with #)."""
    if not path.exists():
        return []
    with open(path) as f:
        rows = [ln for ln in f if not ln.startswith("#")]
    return list(csv.DictReader(rows))


def _fmt(x, scale=1.0, nd=2):
    return "–" if x is None else f"{x * scale:.{nd}f}"


def report_md(metrics: dict, profile: Profile, plant: PlantParams, controller_note: str = "Python float64 reference") -> str:
    """The report: our tables next to the paper's."""
    paper = read_paper_tables()
    P1 = {r["controller"]: r for r in paper if r["table"] == "1"}
    P2 = {(r["run"], r["controller"], r["window"]): r for r in paper if r["table"] == "2"}
    L = [f"# Experiments in simulation: profile `{profile.name}`, plant `{plant.name}`", "",
         f"Controller implementation: {controller_note}. Profile hash `{profile.sha256[:12]}`.",
         "Metrics as defined in docs/model.md; IA and RMSE over the 2 Hz telemetry samples.", "",
         "## E1: step 0.5 -> 0.65 m (Table 1)", "",
         "| controller | overshoot cm | rise s | IA m | RMSE cm | paper overshoot cm | paper rise s | paper IA m | paper RMSE cm | energy µs·s | sign changes/s | Δu RMS µs | PWM range µs |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lab, key in (("ABC_wic", "ABC_wic"), ("ABC_woc", "ABC_woc")):
        m = metrics["E1"][lab]["all"]
        pr = P1.get(key, {})
        L.append(f"| {lab} | {_fmt(m['overshoot_m'], 100, 1)} | {_fmt(m['rise_time_s'])} | {m['ia_m']:.2f} | {m['rmse_m'] * 100:.2f} "
                 f"| {pr.get('overshoot_cm', '–')} | {pr.get('rise_time_s', '–')} | {pr.get('ia', '–')} | {pr.get('rmse_cm', '–')} "
                 f"| {m['energy_us_s']:.0f} | {m['sign_changes_per_s']:.2f} | {m['du_rms_us']:.2f} | {m['pwm_min_us']:.1f}–{m['pwm_max_us']:.1f} |")
    L += ["", "## E2: set-point sequence (Table 2; paper runs a and b)", "",
          "| controller | window | overshoot cm | IA cm | RMSE cm | paper (a) RMSE cm | paper (b) RMSE cm | paper (a) IA cm | energy µs·s | sign changes/s | Δu RMS µs |",
          "|---|---|---|---|---|---|---|---|---|---|---|"]
    for lab, m2 in metrics["E2"].items():
        pkey = "ABC" if lab == "ABC" else "PID" if lab == "PID" else None
        for w in ("T1", "T2", "T3"):
            m = m2[w]
            pa = P2.get(("a", pkey, w), {}) if pkey else {}
            pb = P2.get(("b", pkey, w), {}) if pkey else {}
            L.append(f"| {lab} | {w} | {_fmt(m['overshoot_m'], 100, 1)} | {m['ia_m'] * 100:.0f} | {m['rmse_m'] * 100:.2f} "
                     f"| {pa.get('rmse_cm', '–')} | {pb.get('rmse_cm', '–')} | {pa.get('ia', '–')} "
                     f"| {m['energy_us_s']:.0f} | {m['sign_changes_per_s']:.2f} | {m['du_rms_us']:.2f} |")
    L += ["", "## E3: initial errors about 0.65 m (Fig. 13: within about ±0.04 m)", "",
          "| initial error m | max abs error, last 20 s, cm | RMSE cm | PWM range µs |", "|---|---|---|---|"]
    for lab, m3 in metrics["E3"].items():
        m = m3["ABC_wic"]
        L.append(f"| {lab} | {m['last20s_max_abs_error_m'] * 100:.2f} | {m['all']['rmse_m'] * 100:.2f} "
                 f"| {m['all']['pwm_min_us']:.1f}–{m['all']['pwm_max_us']:.1f} |")
    if metrics.get("E4"):
        L += ["", "## E4: the plant changes under way (net buoyancy -1.0 N at 60 s, slopes -30 % and forward edge "
              "+3 µs over 60-180 s; E2's set-points; 300 s)", "",
              "| controller | RMSE all cm | max abs(e) all cm | RMSE t >= 60 s cm | max abs(e) t >= 60 s cm | "
              "max abs(e) 60-110 s cm | Δu RMS µs |", "|---|---|---|---|---|---|---|"]
        for lab, m4 in metrics["E4"].items():
            a, c4, rl = m4["all"], m4["after_change"], m4["release"]
            L.append(f"| {lab} | {a['rmse_m'] * 100:.2f} | {a['max_abs_error_m'] * 100:.2f} | {c4['rmse_m'] * 100:.2f} "
                     f"| {c4['max_abs_error_m'] * 100:.2f} | {rl['max_abs_error_m'] * 100:.2f} | {a['du_rms_us']:.2f} |")
    if metrics.get("E2_preview"):
        L += ["", "## E2 with the schedule known ahead (docs/preview.md): the preview generator's plan", "",
              "| controller | T1 RMSE cm | T2 RMSE cm | T3 RMSE cm | all RMSE cm | not known: T1 / T2 / T3 / all cm | PWM range µs |",
              "|---|---|---|---|---|---|---|"]
        for lab, m2 in metrics["E2_preview"].items():
            o = metrics["E2"].get(lab)
            old_s = " / ".join(f"{o[w]['rmse_m'] * 100:.2f}" for w in ("T1", "T2", "T3", "all")) if o else "–"
            L.append(f"| {lab} | " + " | ".join(f"{m2[w]['rmse_m'] * 100:.2f}" for w in ("T1", "T2", "T3", "all"))
                     + f" | {old_s} | {m2['all']['pwm_min_us']:.1f}–{m2['all']['pwm_max_us']:.1f} |")
    for key, title in (("E5", "E5: a scheduled dive, steps and ramps (not in the paper; host/experiments.py E5_SCHEDULE)"),
                       ("S", "S: the schedule of --schedule, from its first depth")):
        if not metrics.get(key):
            continue
        L += ["", f"## {title}", "",
              "| controller | RMSE not known cm | max abs(e) not known cm | RMSE known cm | max abs(e) known cm |",
              "|---|---|---|---|---|"]
        for lab, m5 in metrics[key].items():
            k5 = metrics.get(f"{key}_preview", {}).get(lab)
            L.append(f"| {lab} | {m5['all']['rmse_m'] * 100:.2f} | {m5['all']['max_abs_error_m'] * 100:.2f} | "
                     + (f"{k5['all']['rmse_m'] * 100:.2f} | {k5['all']['max_abs_error_m'] * 100:.2f} |" if k5 else "– | – |"))
    L += ["", "## The paper's qualitative claims, checked on these runs and on the paper's own tables", "",
          "| claim | holds here | numbers | holds in the paper's tables |", "|---|---|---|---|"]
    in_paper = paper_claims(paper)
    for claim, ok, nums in claims(metrics, profile):
        key = claim.split(":")[0]
        pp = "; ".join(f"{src}: {'yes' if pok else '**no**'} ({pnums})" for src, pok, pnums in in_paper.get(key, [])) or "–"
        L.append(f"| {claim} | {'yes' if ok else '**no**'} | {nums} | {pp} |")
    L += ["", "Figures: e1.png, e2.png, e3.png" + (", e4.png" if metrics.get("E4") else "") + " in this directory.", ""]
    return "\n".join(L)


def paper_claims(paper: list[dict]) -> dict[str, list[tuple[str, bool, str]]]:
    """The E1 and E2 claims computed on the paper's own Tables 1 and 2 (each run on its own)."""
    out: dict[str, list[tuple[str, bool, str]]] = {}
    t1 = {r["controller"]: r for r in paper if r["table"] == "1"}
    if {"ABC_wic", "ABC_woc"} <= set(t1):
        wic, woc = t1["ABC_wic"], t1["ABC_woc"]
        ok = float(wic["rmse_cm"]) < float(woc["rmse_cm"]) and float(wic["ia"]) < float(woc["ia"])
        out["E1"] = [("Table 1", ok, f"RMSE {wic['rmse_cm']} vs {woc['rmse_cm']} cm, IA {wic['ia']} vs {woc['ia']} m")]
    t2 = {(r["run"], r["controller"], r["window"]): float(r["rmse_cm"]) for r in paper if r["table"] == "2"}
    for run in sorted({k[0] for k in t2}):
        wins = [w for w in ("T1", "T2", "T3") if (run, "ABC", w) in t2 and (run, "PID", w) in t2]
        if not wins:
            continue
        ok = all(t2[(run, "ABC", w)] < t2[(run, "PID", w)] for w in wins)
        nums = ", ".join(f"{w} {t2[(run, 'ABC', w)]:.2f} vs {t2[(run, 'PID', w)]:.2f} cm" for w in wins)
        out.setdefault("E2", []).append((f"Table 2 run {run}", ok, nums))
    return out


def claims(metrics: dict, profile: Profile) -> list[tuple[str, bool, str]]:
    """The paper's qualitative results, computed from the metrics (what the tests assert too)."""
    out = []
    wic, woc = metrics["E1"]["ABC_wic"]["all"], metrics["E1"]["ABC_woc"]["all"]
    out.append(("E1: compensation lowers RMSE and IA", wic["rmse_m"] < woc["rmse_m"] and wic["ia_m"] < woc["ia_m"],
                f"RMSE {wic['rmse_m'] * 100:.2f} vs {woc['rmse_m'] * 100:.2f} cm, IA {wic['ia_m']:.2f} vs {woc['ia_m']:.2f} m"))
    if "ABC" in metrics["E2"] and "PID" in metrics["E2"]:
        a, p = metrics["E2"]["ABC"], metrics["E2"]["PID"]
        ok = all(a[w]["rmse_m"] < p[w]["rmse_m"] for w in ("T1", "T2", "T3"))
        out.append(("E2: ABC RMSE below PID in every window", ok,
                    ", ".join(f"{w} {a[w]['rmse_m'] * 100:.2f} vs {p[w]['rmse_m'] * 100:.2f} cm" for w in ("T1", "T2", "T3"))))
    worst = max(v["ABC_wic"]["last20s_max_abs_error_m"] for v in metrics["E3"].values())
    out.append(("E3: every initial error ends within ±0.04 m (last 20 s)", worst <= 0.04, f"worst {worst * 100:.2f} cm"))
    lo, hi = profile.neutral_us + profile.u_cl, profile.neutral_us + profile.u_cr
    ms = [metrics["E1"]["ABC_wic"]["all"], metrics["E2"]["ABC"]["all"]] + [v["ABC_wic"]["all"] for v in metrics["E3"].values()]
    inside = all(lo <= m["pwm_min_us"] and m["pwm_max_us"] <= hi for m in ms)
    dz = sum(m.get("deadzone_samples", 0) for m in ms)
    out.append(("ABC (with compensation) inside saturation, never strictly inside the dead-zone", inside and dz == 0,
                f"PWM {min(m['pwm_min_us'] for m in ms):.1f}-{max(m['pwm_max_us'] for m in ms):.1f} µs, {dz} samples in the dead-zone"))
    return out


def write_outputs(out: Path, metrics: dict, runs: dict, profile: Profile, plant: PlantParams,
                  controller_note: str = "Python float64 reference") -> Path:
    """Write metrics.json, report.md, e1-e3.png and one CSV per run into `out`; return the report path."""
    from .plots import plot_experiment

    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=1, sort_keys=True) + "\n")
    for (exp, label), r in runs.items():
        r.write_csv(out / f"{exp.lower()}_{label.replace('.', 'p').replace('-', 'm')}.csv")
    for exp in [e for e in ("E1", "E2", "E3", "E4", "E2_preview", "E5", "E5_preview", "S", "S_preview") if any(k[0] == e for k in runs)]:
        plot_experiment({lab: r for (e, lab), r in runs.items() if e == exp}, profile, out / f"{exp.lower()}.png",
                        title=f"{exp} ({controller_note})")
    rep = out / "report.md"
    rep.write_text(report_md(metrics, profile, plant, controller_note))
    return rep

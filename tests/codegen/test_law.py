"""The law language (codegen/law): the float64 form reproduces the deleted hand reference, the batched
form equals the scalar one, the round-off bound holds and is tight, bad laws are refused in one line
naming file:line, and the layering holds (codegen imports no host; a law's names live in its module)."""
import ast
import io
import math
import re
import tokenize
from pathlib import Path

import numpy as np
import pytest

from codegen.law import LawError, trace
from codegen.law.design import FloatController, fixed_design
from codegen.law.floatgen import BatchLaw, FloatLaw
from codegen.law.roundoff import report
from codegen.profile import load_profile

ROOT = Path(__file__).resolve().parents[2]
GOLD = ROOT / "tests" / "golden" / "float_ref" / "float_ref.npz"


@pytest.fixture(scope="module")
def pid():
    return load_profile("pid")


# ---- the float64 form against the hand-written reference it replaced ---------------------------
def test_pid_law_reproduces_the_deleted_float_reference_to_1e_9_m():
    from host.experiments import E1_SCHEDULE, E2_SCHEDULE, E3_ERRORS, WARMUP_S
    from host.plant import load_plant
    from host.sim import simulate

    gold = np.load(GOLD)
    p, plant = load_profile("paper"), load_plant("paper_vehicle")
    runs = [("E1", 0.5, E1_SCHEDULE, 85.0), ("E2", 0.5, E2_SCHEDULE, 267.0)] + \
        [(f"E3_{e0:+.2f}", 0.65 + e0, E1_SCHEDULE, 85.0) for e0 in E3_ERRORS]
    worst = 0.0
    for name, z0, sched, dur in runs:
        r = simulate(p, plant, "pid", z0, sched, dur, warmup=WARMUP_S)
        want = gold[f"paper/pid/{name}/z"]
        assert len(r.z) == len(want)
        worst = max(worst, float(np.max(np.abs(r.z - want))))
    assert worst <= 1e-9, worst


def test_batched_form_equals_the_scalar_form_lane_by_lane(pid):
    g = trace("pid", pid)
    n = 7
    rng = np.random.default_rng(3)
    b = BatchLaw(g, n)
    scalars = [FloatLaw(g) for _ in range(n)]
    bs, ss = b.init(), [s.init() for s in scalars]
    for k in range(300):
        zm = np.rint(rng.uniform(0, 2e6, n))
        zd = np.full(n, 650_000.0 if k < 150 else 300_000.0)
        bs, bsig = b.step(bs, {"zm": zm, "zd": zd})
        for i, s in enumerate(scalars):
            ss[i], sig = s.step(ss[i], {"zm": float(zm[i]), "zd": float(zd[i])})
            assert sig["u"] == bsig["u"][i] and ss[i]["integral"] == bs["integral"][i]


# ---- the round-off bound -----------------------------------------------------------------------
def test_round_off_bound_holds_and_is_no_looser_than_4x_what_is_seen(pid):
    rows = report(fixed_design(pid), n=20_000, seed=5)
    assert {r["field"] for r in rows} >= {"u", "pwm", "integral", "z", "e"}
    for r in rows:
        assert r["holds"], r
        if r["field"] != "pwm" and r["seen"] > 0:   # pwm: one whole-µs flip, seen only near a .5
            assert r["ratio"] <= 4.0, r
    # the bound is not vacuous: u within a thousandth of a µs of exact arithmetic
    assert next(r for r in rows if r["field"] == "u")["bound"] < 1e-3


# ---- bad laws ----------------------------------------------------------------------------------
GOOD = '''from codegen.law import clip, round_int, sqrt, select
NAME = "tlaw"
TITLE = "T"
TELEMETRY = ("TSTATE", 9, ())


def build(L, p):
    zm = L.input("zm", 0, 10_000_000, "µm")
    zd = L.input("zd", 0, 10_000_000, "µm")
    kp = L.param("kp", "pid.kp_us_per_m")
    x = L.state("x", bound=(-10.0, 10.0))
    e = L.let("e", zm - zd, "µm")
    u = L.let("u", clip((kp * 1e-6) * e + x, p.u_cl, p.u_cr), "µs")
    L.let("pwm", p.neutral_us + round_int(u), "µs")
    L.next(x, clip(x + 1e-8 * e, -10.0, 10.0))
'''
BAD = {
    "unbounded state": ('    x = L.state("x", bound=(-10.0, 10.0))', '    x = L.state("x")  # HERE',
                        '    L.next(x, clip(x + 1e-8 * e, -10.0, 10.0))', '    L.next(x, x + 1e-8 * e)'),
    "divisor through 0": ('    e = L.let("e", zm - zd, "µm")', '    e = L.let("e", 1.0 / (zm - zd), "µm")  # HERE'),
    "sqrt below 0": ('    e = L.let("e", zm - zd, "µm")', '    e = L.let("e", sqrt(zm - zd), "µm")  # HERE'),
    "python if": ('    e = L.let("e", zm - zd, "µm")', '    e = L.let("e", zm - zd if zm > zd else zd - zm, "µm")  # HERE'),
    "missing key": ('    kp = L.param("kp", "pid.kp_us_per_m")', '    kp = L.param("kp", "pid.no_such_key")  # HERE'),
    "tunable without a box": ('    kp = L.param("kp", "pid.kp_us_per_m")',
                              '    kp = L.tunable("kq", "pid.kp_us_per_m", "T_KQ")  # HERE'),
    "state without next": ('    L.next(x, clip(x + 1e-8 * e, -10.0, 10.0))', '    pass'),
    "pwm not whole": ('    L.let("pwm", p.neutral_us + round_int(u), "µs")', '    L.let("pwm", p.neutral_us + u, "µs")  # HERE'),
}
FIX = {"unbounded state": "clip its next value", "divisor through 0": "away from 0", "sqrt below 0": ">= 0",
       "python if": "select(cond, a, b)", "missing key": "add it to the profile", "tunable without a box": "box",
       "state without next": "L.next(x", "pwm not whole": "round_int"}


def test_a_good_law_file_traces_and_designs(tmp_path, pid):
    f = tmp_path / "tlaw.py"
    f.write_text(GOOD)
    F = fixed_design(pid, str(f))
    assert {d.name for d in F.g.signals} == {"e", "u", "pwm"}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_law_is_refused_in_one_line_naming_file_line_and_fix(tmp_path, pid, case):
    src = GOOD
    edits = BAD[case]
    for old, new in zip(edits[::2], edits[1::2]):
        assert old in src
        src = src.replace(old, new)
    f = tmp_path / f"bad_{case.replace(' ', '_')}.py"
    f.write_text(src)
    with pytest.raises(LawError) as e:
        fixed_design(pid, str(f))
    msg = str(e.value)
    assert "\n" not in msg
    lines = src.splitlines()
    here = next((i + 1 for i, ln in enumerate(lines) if "# HERE" in ln), None)
    m = re.match(r"^(.+?):(\d+): ", msg)
    assert m and Path(m.group(1)).resolve() == f.resolve(), msg
    if here is not None:
        assert int(m.group(2)) == here, msg
    assert FIX[case] in msg, msg


def test_a_law_file_that_does_not_import_is_one_line(tmp_path, pid):
    f = tmp_path / "broken.py"
    f.write_text("NAME = 'x'\nimport no_such_module_here\n")
    with pytest.raises(LawError, match=r"broken.py:2: the law file failed to import") as e:
        fixed_design(pid, str(f))
    assert "\n" not in str(e.value)


# ---- layering ----------------------------------------------------------------------------------
def _imports(path: Path, top_only: bool) -> set:
    tree = ast.parse(path.read_text())
    nodes = tree.body if top_only else list(ast.walk(tree))
    out = set()
    pkg = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    for n in nodes:
        if isinstance(n, ast.Import):
            out |= {a.name for a in n.names}
        elif isinstance(n, ast.ImportFrom):
            if n.level:
                base = pkg.split(".")[: len(pkg.split(".")) - n.level + 1]
                mod = ".".join(base + ([n.module] if n.module else []))
                out.add(mod)
                out |= {f"{mod}.{a.name}" for a in n.names}
            else:
                out.add(n.module)
    return out


def test_codegen_imports_nothing_of_host():
    bad = [(p, m) for p in (ROOT / "codegen").rglob("*.py") for m in _imports(p, top_only=False)
           if m == "host" or m.startswith("host.")]
    assert not bad, bad


def test_no_import_cycles_among_codegen_modules():
    mods = {".".join(p.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__"): p
            for p in (ROOT / "codegen").rglob("*.py")}
    graph = {m: {i for i in _imports(p, top_only=True) if i in mods and i != m} for m, p in mods.items()}
    seen, stack, cycles = set(), [], []

    def visit(m):
        if m in stack:
            cycles.append(stack[stack.index(m):] + [m])
            return
        if m in seen:
            return
        seen.add(m)
        stack.append(m)
        for n in graph[m]:
            visit(n)
        stack.pop()

    for m in sorted(graph):
        visit(m)
    assert not cycles, cycles


def _code_identifiers(path: Path) -> set:
    """Identifiers of a file's code, comments and strings left out (Python by tokens, C and Jinja by a
    strip of comments and string literals)."""
    text = path.read_text()
    if path.suffix == ".py":
        out = set()
        for tok in tokenize.generate_tokens(io.StringIO(text).readline):
            if tok.type == tokenize.NAME:
                out.add(tok.string)
        return out
    text = re.sub(r"/\*.*?\*/|//[^\n]*|\{#.*?#\}|\"(\\.|[^\"\\])*\"", " ", text, flags=re.S)
    return set(re.findall(r"[A-Za-z_][A-Za-z0-9_]*", text))


#: what may name a law module's names outside codegen/laws: the ArduSub-style cascade (a float64 baseline,
#: not generated, so not a law module: codegen/reference.py and its batch form); the profile schema knows
#: no law's keys (a law module's SECTIONS and check_profile validate its own sections)
HAND_COPIES = {"codegen/reference.py", "host/sweep/batchctl.py"}


def test_a_law_modules_names_appear_nowhere_else():
    """Every state, parameter and tunable name of the bundled law modules (those not shared with the
    firmware's contract; on each of their bundled profiles) appears in no module outside codegen/laws
    and in no template."""
    import keyword

    from codegen.contract import COMMON_STATE_FIELDS
    from codegen.laws import BUNDLED

    from codegen.law.trace import load_module

    names = set()
    for law in BUNDLED:
        mod = load_module(law)
        for prof in getattr(mod, "PROFILES", (getattr(mod, "PROFILE", law),)):
            g = trace(law, load_profile(prof))
            names |= {d.name for d in g.law.decls.values() if d.kind in ("state", "param", "tunable")}
    names -= set(COMMON_STATE_FIELDS) | {"u"} | set(keyword.kwlist)
    names = {n for n in names if len(n) >= 2}     # one letter (z, v, a, r, e) is every module's local
    files = [f for f in list((ROOT / "codegen").rglob("*.py")) + list((ROOT / "host").rglob("*.py"))
             + list((ROOT / "codegen" / "templates").glob("*.j2")) + list((ROOT / "firmware_stm32").rglob("*.[ch]"))
             if "laws" not in f.relative_to(ROOT).parts]
    hits = {}
    for f in files:
        rel = str(f.relative_to(ROOT))
        if rel in HAND_COPIES:
            continue
        common = _code_identifiers(f) & names
        if common:
            hits[rel] = sorted(common)
    assert not hits, hits


def test_module_sizes():
    for f in (ROOT / "codegen" / "laws").glob("*.py"):
        assert len(f.read_text().splitlines()) <= 250, f
    for f in (ROOT / "codegen" / "law").glob("*.py"):
        assert len(f.read_text().splitlines()) <= 500, f


def test_float_controller_reports_and_tunes_like_the_c_api(pid):
    c = FloatController(pid, "pid")
    st = c.init()
    assert [t.param for t in c.tunables] == ["PID_KP", "PID_KI", "PID_KD"]
    assert not c.tunable_set(0, math.nan) and not c.tunable_set(0, 1e9) and not c.tunable_set(5, 600.0)
    assert c.tunable_set(0, 900.0) and c.tunable_get(0) == 900.0
    st, out = c.step(st, 0.5, 0.65)
    assert out.pwm == pid.neutral_us + out.u and out.z_hat == pytest.approx(0.5)
    c.init()
    assert c.tunable_get(0) == pid.raw["pid"]["kp_us_per_m"]


def test_the_equation_map_in_docs_is_current():
    """docs/model.md's law tables are generated from the labels (python -m codegen.law.eqmap docs/model.md)."""
    from codegen.law.eqmap import current

    for doc in ("model.md", "laws.md"):
        assert current(ROOT / "docs" / doc), "run: python -m codegen.law.eqmap"


def test_the_float32_form_of_a_law_is_bit_for_bit_with_its_c_and_close_to_float64():
    """ADRC in float32 (codegen/law/f32.py): the twin and the host C 0 ulp apart with the tunable
    changed during the run, and the float32 step within 1 µs of the float64 law's command."""
    from host.verify import verify

    p = load_profile("adrc").with_changes(numeric="f32")
    res = verify(p, 4000, runs=2, seed=4)
    assert res.mismatch is None and res.max_lsb_diff == 0 and res.gain_changes > 0
    from codegen.variants import variant_for

    twin = variant_for(p).twin(p)
    ref = FloatController(load_profile("adrc"), "adrc")
    st, fs = twin.init(), ref.init()
    worst = 0.0
    rng = np.random.default_rng(0)
    for k in range(1500):
        z = 0.5 + 0.1 * np.sin(k / 60.0) + 0.002 * rng.standard_normal()
        zu = int(round(z * 1e6))
        st = twin.step(st, zu, 650_000)
        fs, out = ref.step(fs, zu / 1e6, 0.65)
        worst = max(worst, abs(st.u - out.u))
    assert worst < 1.0, worst


@pytest.mark.skipif(__import__("shutil").which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc not installed")
def test_the_float32_law_on_the_emulated_cortex_m4():
    pytest.importorskip("unicorn")
    from host.verify import verify

    p = load_profile("adrc").with_changes(numeric="f32")
    res = verify(p, 1000, runs=2, seed=6, target="arm")
    assert res.mismatch is None and res.max_lsb_diff == 0
    assert 0 < res.instructions_per_step["max"] < 307      # the PID's worst 205, plus 50 %


GAUSS = """'''A P law whose gain fades with the error through a Gaussian weight (exp_neg), for the tests.'''
import math

from codegen.law import clip, exp_neg, round_int

NAME = "gauss"
TITLE = "Gauss"
TELEMETRY = ("GSTATE", 11, ("w",))


def build(L, p):
    zm = L.input("zm", 0, 10_000_000, "µm")
    zd = L.input("zd", 0, 10_000_000, "µm")
    kp = L.tunable("kp", "pid.kp_us_per_m", "G_KP", "µs/m", box=lambda v: (0.5 * v, 2.0 * v))
    with L.eq("G1", "e, clamped to +-0.3 m, and its Gaussian weight"):
        e = L.let("e", clip(zm - zd, -300_000.0, 300_000.0), "µm")
        x = e * (1.0 / 100_000.0)
        w = L.let("w", exp_neg(0.5 * (x * x)), "")
    with L.eq("G2", "u = -kp e (1 + w)"):
        u = L.let("u", clip(-((kp * 1e-6) * e) * (1.0 + w), p.u_cl, p.u_cr), "µs")
        L.let("pwm", p.neutral_us + clip(round_int(u), math.ceil(p.u_cl), math.floor(p.u_cr)), "µs")
    L.telemetry_value("w", w)
"""


def test_the_table_exponential_is_bit_for_bit_and_bounded(tmp_path, pid):
    """exp_neg in a law of the user's: the twin and the C 0 LSB apart, the table's output within its
    round-off bound of exp(-x) (interpolation and rounding), a square's range kept >= 0."""
    from host.verify import verify

    f = tmp_path / "gauss_law.py"
    f.write_text(GAUSS)
    res = verify(pid.with_changes(law=str(f)), 4000, runs=2, seed=8)
    assert res.mismatch is None and res.max_lsb_diff == 0
    rows = {r["field"]: r for r in report(fixed_design(pid, str(f)), n=5000, seed=3)}
    assert all(r["holds"] for r in rows.values()), rows
    assert 0 < rows["w"]["seen"] <= rows["w"]["bound"] < 2e-4
    g = trace(str(f), pid)
    q = next(n for n in g.nodes if n.op == "expn").args[0]
    from codegen.law.ranges import analyse

    assert analyse(g)[0][q.id][0] == 0.0      # x * x of one value: its range starts at 0, not below


BALL = """'''Three adapted gains on (1, e, e^2), their vector projected onto a ball (project_ball), for the tests.'''
import math

from codegen.law import clip, project_ball, round_int

NAME = "ball"
TITLE = "Ball"
TELEMETRY = ("BSTATE", 12, ())
R = 20.0


def build(L, p):
    zm = L.input("zm", 0, 10_000_000, "µm")
    zd = L.input("zd", 0, 10_000_000, "µm")
    th = [L.state(f"th{i}", 0.0, bound=(-R, R), unit="µs") for i in range(3)]
    with L.eq("B1", "e in m, the basis (1, e, e^2)"):
        e = L.let("e", clip(zm - zd, -300_000.0, 300_000.0) * 1e-6, "m")
        basis = (L.wrap(1.0), e, e * e)
    with L.eq("B2", "u = -theta . basis"):
        s = th[0] * basis[0] + th[1] * basis[1] + th[2] * basis[2]
        u = L.let("u", clip(-s, p.u_cl, p.u_cr), "µs")
        L.let("pwm", p.neutral_us + clip(round_int(u), math.ceil(p.u_cl), math.floor(p.u_cr)), "µs")
    with L.eq("B3", "theta += dt gamma e basis, projected onto ||theta|| <= R"):
        new = [t + (p.dt * 50.0) * e * b for t, b in zip(th, basis)]
        for t, v in zip(th, project_ball(new, R)):
            L.next(t, v)
"""


def test_projection_onto_a_ball_keeps_the_states_bounded_bit_for_bit(tmp_path, pid):
    """project_ball (the ABC's eq. 29 kind of projection) in a law of the user's: accepted with the states'
    declared bound (each component of a projected vector lies in [-R, R]), twin and C 0 LSB apart, and the
    twin's vector never leaves the ball by more than its round-off while the projection acts."""
    from codegen.variants import variant_for
    from host.verify import verify

    f = tmp_path / "ball_law.py"
    f.write_text(BALL)
    prof = pid.with_changes(law=str(f))
    res = verify(prof, 4000, runs=2, seed=9)
    assert res.mismatch is None and res.max_lsb_diff == 0
    F = fixed_design(pid, str(f))
    rows = {r["field"]: r for r in report(F, n=5000, seed=4)}
    assert all(r["holds"] for r in rows.values()), rows
    twin = variant_for(prof).twin(prof)
    st = twin.init()
    frac = [F.fmt(f"th{i}") for i in range(3)]
    worst, projected = 0.0, 0
    for k in range(4000):          # a large error for long: the adaptation drives the vector to the ball
        st = twin.step(st, 2_000_000, 1_700_000 if (k // 500) % 2 else 2_300_000)
        norm = sum((getattr(st, f"th{i}") * 2.0 ** -frac[i]) ** 2 for i in range(3)) ** 0.5
        worst = max(worst, norm)
        projected += norm > 19.0
    assert projected > 100 and worst <= 20.0 + 3 * max(rows[f"th{i}"]["bound"] for i in range(3)), worst

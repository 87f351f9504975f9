"""Generated C: reproducible, self-contained, warning-free on host and Cortex-M4, no floats, refusals."""
import re
import shutil
import subprocess

import pytest

from codegen.law import LawError
from codegen.law.design import fixed_design
from codegen.generate import OUTPUTS, generate, render
from codegen.profile import ProfileError, load_profile
from codegen.profile_cases import variant_profiles as profiles
from codegen.laws.abc_profile import settings as S

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wshadow", "-Wconversion", "-Werror", "-pedantic"]
ARM = shutil.which("arm-none-eabi-gcc")


def test_same_profile_byte_identical(tmp_path):
    p = load_profile()
    generate(p, tmp_path / "a")
    generate(p, tmp_path / "b")
    for name in OUTPUTS:
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes()
    other = render(p.with_changes(gains={"kappa": 0.2}))
    assert other["abc_config.h"] != (tmp_path / "a" / "abc_config.h").read_text()


def test_preamble_names_template_and_profile():
    p = load_profile()
    files = render(p)
    for name, text in files.items():
        head = text[:400]
        assert "Do not edit" in head and "template" in head and p.name in head and p.sha256 in head, name
        assert not re.search(r"20\d\d-\d\d-\d\d", text), name  # no timestamps


@pytest.mark.parametrize("name", list(profiles()))
def test_self_contained_host_build_strict(tmp_path, name):
    generate(profiles()[name], tmp_path)
    r = subprocess.run(["gcc", *STRICT, "-c", "abc_controller.c", "-o", "x.o"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""


def test_no_float_no_heap_no_recursion():
    files = render(load_profile())
    # the controller's files; abc_law.h is the firmware's telemetry glue (MAVLink's arrays are float)
    code = "\n".join(re.sub(r"/\*.*?\*/", "", t, flags=re.S) for n, t in files.items() if n != "abc_law.h")
    # the one place a float appears: the tunable-gain API (its argument, result and table; the
    # setter works on the float's bits, and the PIL checks the object has no float arithmetic)
    api = re.compile(r"typedef struct \{[^}]*\} abc_tunable_t;|"
                     r"\b(?:int|float) abc_tunable_(?:set|get)\([^)]*\)\s*(?:;|\{.*?\n\})", re.S)
    assert len(api.findall(code)) == 5
    code = api.sub("", code)
    assert not re.search(r"\b(float|double)\b", code)
    assert not re.search(r"\b(malloc|calloc|realloc|free)\b", code)
    # call graph of the generated source: no function reaches itself
    src = re.sub(r"/\*.*?\*/", "", files["abc_controller.c"] + files["abc_fixed.h"], flags=re.S)
    defs = {m.group(1): m.start() for m in re.finditer(r"^\w[\w\s\*]*?\b(\w+)\s*\([^;{]*\)\s*\{", src, re.M)}
    assert {"abc_step", "abc_init", "abcq_mul_q"} <= set(defs)
    order = sorted(defs.items(), key=lambda kv: kv[1])
    bodies = {n: src[s:(order[i + 1][1] if i + 1 < len(order) else len(src))] for i, (n, s) in enumerate(order)}
    calls = {n: {m for m in defs if m != n and re.search(rf"\b{m}\s*\(", b.split("{", 1)[1])} | (
        {n} if re.search(rf"\b{n}\s*\(", b.split("{", 1)[1]) else set()) for n, b in bodies.items()}
    for start in calls:
        seen, todo = set(), list(calls[start])
        while todo:
            f = todo.pop()
            assert f != start, f"recursion through {start}"
            if f not in seen:
                seen.add(f)
                todo += calls.get(f, ())


@pytest.mark.skipif(ARM is None, reason="arm-none-eabi-gcc not installed (apt-get install gcc-arm-none-eabi)")
@pytest.mark.parametrize("fabi", ["soft", "hard"])
@pytest.mark.parametrize("name", ["paper", "rules25"])
def test_cortex_m4_build_and_no_float_helpers(tmp_path, fabi, name):
    generate(profiles()[name], tmp_path)
    flags = ["-mcpu=cortex-m4", "-mthumb", f"-mfloat-abi={fabi}", "-Os", "-ffunction-sections", *STRICT]
    if fabi == "hard":
        flags.append("-mfpu=fpv4-sp-d16")
    r = subprocess.run([ARM, *flags, "-c", "abc_controller.c", "-o", "c.o"], cwd=tmp_path, capture_output=True, text=True)
    assert r.returncode == 0 and r.stderr == "", r.stderr
    nm = subprocess.run(["arm-none-eabi-nm", "-u", "c.o"], cwd=tmp_path, capture_output=True, text=True).stdout
    undefined = {ln.split()[-1] for ln in nm.splitlines() if ln.strip()}
    assert not {u for u in undefined if re.match(r"__aeabi_[fd]|__aeabi_[il]2[fd]|__(add|sub|mul|div)[sd]f3", u)}, undefined
    assert not {u for u in undefined if u in ("malloc", "free", "calloc", "realloc")}


def test_profile_that_cannot_fit_is_refused_before_writing(tmp_path):
    # 500 m fits every C type of the firmware's settings, but not the fixed-point design
    p = load_profile().with_changes(sensor={"depth_range_m": [0.0, 500.0]})
    out = tmp_path / "gen"
    with pytest.raises((ProfileError, LawError)) as ei:
        generate(p, out)
    msg = str(ei.value)
    assert "range" in msg and "abc.py:" in msg and "[eq. " in msg   # the node's law line and equation label
    assert "\n" not in msg
    assert not out.exists()


def test_cli_refusal_one_line(tmp_path):
    import sys

    bad = tmp_path / "deep.toml"
    text = (load_profile.__globals__["PROFILE_DIR"] / "paper.toml").read_text()
    bad.write_text(text.replace("depth_range_m = [0.0, 10.0]", "depth_range_m = [0.0, 500.0]"))
    out = tmp_path / "gen"
    r = subprocess.run([sys.executable, "-m", "host.cli", "generate", "--profile", str(bad), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert len(r.stderr.strip().splitlines()) == 1 and "does not fit int32" in r.stderr
    assert not out.exists()


def test_design_ranges_contain_the_projection_bounds():
    p = load_profile()
    F = fixed_design(p)
    r = {d.name: (F.ranges[d.node.id], F.frac[d.node.id]) for d in F.g.states + F.g.signals}
    (th_lo, th_hi), th_f = r["theta0"]
    assert th_hi >= S(p).omega1 and th_lo <= -S(p).omega1 and (th_hi * 1.25) * 2**th_f < 2**31
    assert r["dm"][0][1] >= S(p).omega2
    assert r["u"][0][1] >= p.u_cr and r["u"][0][0] <= p.u_cl

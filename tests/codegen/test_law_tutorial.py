"""docs/laws.md's tutorial, run: the law written from the page into a temporary directory and every
command of the page run in order (abcdepth from this interpreter's environment; `make firmware` with
FIRMWARE_OUT in the temporary directory so the checkout's build stays).  Then the refusals through the
CLI: a bad law file gives exit 2, one line naming the law file and line, and nothing written."""
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "laws.md"
BIN = Path(sys.executable).parent
HAVE_ARM = shutil.which("arm-none-eabi-gcc") is not None


def _tutorial():
    text = DOC.read_text()
    part = text[text.index("## Tutorial"):text.index("## The equation map")]
    law = re.search(r"```python\n(.*?)```", part, re.S).group(1)
    cmds = [ln.strip() for block in re.findall(r"```sh\n(.*?)```", part, re.S) for ln in block.splitlines()
            if ln.strip() and not ln.startswith("#")]
    return law, cmds


def _argv(cmd: str, tmp: Path, pty: str | None = None) -> list[str]:
    words = cmd.split()
    if words[0] == "abcdepth":
        words[0] = str(BIN / "abcdepth")
    elif words[0] == "make":
        words = ["make", "-s", "-C", str(ROOT)] + words[1:] + [f"FIRMWARE_OUT={tmp / 'build' / 'firmware'}",
                                                             f"PY={sys.executable}", f"ABCDEPTH={BIN / 'abcdepth'}"]
        words = [f"LAW={tmp / 'my_law.py'}" if w == "LAW=my_law.py" else w for w in words]
    return [pty if w == "PTY" else w for w in words]


@pytest.mark.skipif(not HAVE_ARM, reason="the tutorial builds the firmware: arm-none-eabi-gcc not installed")
def test_the_tutorial_runs_from_an_empty_directory(tmp_path):
    law, cmds = _tutorial()
    assert len(law.splitlines()) <= 60          # a PI law with anti-windup in at most 60 lines
    (tmp_path / "my_law.py").write_text(law)
    results = {}
    vehicle = None
    try:
        for cmd in cmds:
            if cmd.startswith("abcdepth vehicle"):
                vehicle = subprocess.Popen(_argv(cmd, tmp_path), cwd=tmp_path, stdout=subprocess.PIPE,
                                           stderr=subprocess.PIPE, text=True)
                pty = vehicle.stdout.readline().strip()  # the vehicle prints its pty once it listens
                assert pty.startswith("/dev/"), vehicle.stderr.read()
                continue
            r = subprocess.run(_argv(cmd, tmp_path, pty if vehicle else None), cwd=tmp_path, capture_output=True,
                               text=True, timeout=900)
            assert r.returncode == 0, f"{cmd}\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}"
            results[cmd] = r
    finally:
        if vehicle is not None:
            vehicle.kill()
            vehicle.wait()
    sims = {c: json.loads(r.stdout.strip().splitlines()[-1]) for c, r in results.items() if c.startswith("abcdepth sim")}
    assert len(sims) == 3
    for c, m in sims.items():
        assert m["last20s_max_abs_error_m"] <= 0.04, (c, m)      # E1 within 4 cm in the last 20 s (the ELF too)
    verifies = [r for c, r in results.items() if c.startswith("abcdepth verify")]
    assert len(verifies) == 2 and all("0 LSB difference" in r.stderr + r.stdout for r in verifies)
    assert "200000 steps" in verifies[0].stderr + verifies[0].stdout
    assert json.loads((tmp_path / "sweep" / "summary.json").read_text())
    assert (tmp_path / "generated" / "abc_controller.c").is_file()
    assert (tmp_path / "build" / "firmware" / "abc-depth.elf").is_file()
    rows = (tmp_path / "log.csv").read_text().splitlines()
    head = rows[0].split(",")
    got = [dict(zip(head, r.split(","))) for r in rows[1:]]
    assert got and all(g["law"] == "pi" and "rate_m_s=" in g["law_values"] and "integral_us=" in g["law_values"]
                       for g in got)


BAD = {
    "unbounded state": ('    integ = L.state("integral", 0.0, bound=(-lim, lim), unit="µs")',
                        '    integ = L.state("integral", 0.0, unit="µs")  # HERE',
                        "        L.next(integ, select(held, integ, clip(integ + (ki * (p.dt * 1e-6)) * ev, -lim, lim)))",
                        "        L.next(integ, integ + (ki * (p.dt * 1e-6)) * ev)"),
    "divisor through 0": ('        ev = L.let("ev", v_n - w, "µm/s", "rate error")',
                          '        ev = L.let("ev", 1e6 / (v_n - w), "µm/s", "rate error")  # HERE'),
    "if on a traced value": ('        ev = L.let("ev", v_n - w, "µm/s", "rate error")',
                             '        ev = L.let("ev", v_n - w if v_n > w else w - v_n, "µm/s")  # HERE'),
    "missing profile key": ('    kz = L.param("kz", "pi.depth_gain_per_s", "1/s", default=0.6)',
                            '    kz = L.param("kz", "pi.depth_gain_per_s", "1/s")  # HERE'),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_law_file_is_refused_by_the_cli(tmp_path, case):
    law, _ = _tutorial()
    edits = BAD[case]
    for old, new in zip(edits[::2], edits[1::2]):
        assert old in law, old
        law = law.replace(old, new)
    f = tmp_path / "bad_law.py"
    f.write_text(law)
    here = next(i + 1 for i, ln in enumerate(law.splitlines()) if "# HERE" in ln)
    out = tmp_path / "gen"
    r = subprocess.run([str(BIN / "abcdepth"), "generate", "--profile", "pid", "--law", str(f), "--out", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and f"{f}:{here}:" in lines[0], r.stderr
    assert not out.exists()


def test_a_profile_names_its_law_file_relative_to_itself(tmp_path):
    """`law = "my_law.py"` in a profile (relative to the profile's file) flies that law: the same C as
    --law; a path with no file there is one line naming the key."""
    from codegen.generate import render
    from codegen.profile import ProfileError, load_profile

    law, _ = _tutorial()
    (tmp_path / "laws").mkdir()
    (tmp_path / "laws" / "my_law.py").write_text(law)
    text = (ROOT / "codegen" / "profiles" / "pid.toml").read_text()
    prof_file = tmp_path / "mine.toml"
    prof_file.write_text('law = "laws/my_law.py"\n' + text.replace('name = "pid"', 'name = "mine"'))
    p = load_profile(prof_file)
    assert p.law_path == str((tmp_path / "laws" / "my_law.py").resolve())
    via_flag = load_profile("pid").with_changes(law=str(tmp_path / "laws" / "my_law.py"))
    a, b = render(p)["abc_controller.c"], render(via_flag)["abc_controller.c"]
    strip = lambda s: "\n".join(ln for ln in s.splitlines() if "sha256" not in ln and "profile '" not in ln)  # noqa: E731
    assert strip(a) == strip(b) and "PI3" in a
    prof_file.write_text('law = "nowhere.py"\n' + text)
    with pytest.raises(ProfileError, match=r"law = 'nowhere.py': no law file there") as e:
        load_profile(prof_file)
    assert "\n" not in str(e.value)


def test_the_whole_firmware_on_the_host_port_flies_a_law_file(tmp_path):
    law, _ = _tutorial()
    (tmp_path / "my_law.py").write_text(law)
    r = subprocess.run([str(BIN / "abcdepth"), "sim", "--profile", "pid", "--law", str(tmp_path / "my_law.py"),
                        "--controller", "firmware", "--duration", "85", "--json"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    m = json.loads(r.stdout.strip().splitlines()[-1])
    assert m["last20s_max_abs_error_m"] <= 0.04, m

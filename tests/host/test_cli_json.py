"""Issue 25, findings 10 and 11: with --json, stdout holds the command's one JSON document (on failure that
document or nothing) and every message goes to stderr; the bad inputs listed there end in one line on stderr,
exit 2 and nothing left behind."""
import json
import shutil
import subprocess
from pathlib import Path

import pytest

from host.cli import main

ROOT = Path(__file__).resolve().parents[2]


def run(capsys, argv):
    rc = main(argv)
    out, err = capsys.readouterr()
    return rc, out, err


def one_document(out: str):
    """stdout parses as exactly one JSON document (json.loads refuses anything after it)."""
    return json.loads(out)


@pytest.fixture(scope="module")
def elf(tmp_path_factory):
    try:
        import elftools  # noqa: F401
        import unicorn  # noqa: F401
    except ImportError:
        pytest.skip("the virtual board needs unicorn + pyelftools (the pil extra)")
    if shutil.which("arm-none-eabi-gcc") is None:
        pytest.skip("the virtual board's image needs arm-none-eabi-gcc")
    from codegen.generate import generate
    from codegen.profile import load_profile
    from codegen.telemetry import generate_mavlink

    base = tmp_path_factory.mktemp("json_fw")
    generate(load_profile(), base / "generated")
    mav = generate_mavlink(base / "mavlink")
    r = subprocess.run(["make", "-s", "-C", str(ROOT / "firmware_stm32"), "firmware", f"BUILD={base / 'b'}",
                        f"GEN={base / 'generated'}", f"MAVLINK={mav}"], capture_output=True, text=True)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return base / "b" / "abc-depth.elf"


@pytest.fixture()
def bad_files(tmp_path):
    junk = tmp_path / "junk.elf"
    junk.write_text("not an image\n")
    return junk


def garbage_after_header(elf: Path, tmp_path: Path) -> Path:
    p = tmp_path / "garbage.elf"
    p.write_bytes(elf.read_bytes()[:64] + bytes(range(256)) * 20)   # a valid ELF header, then no ELF
    return p


def test_every_json_command_success_and_failure(capsys, tmp_path, elf):
    # (argv on success, argv on failure, exit code of the failure)
    p57 = tmp_path / "p57.toml"   # the default profile with another baud: the image's USART is then "wrong"
    p57.write_text((ROOT / "codegen" / "profiles" / "paper.toml").read_text().replace("baud = 9600", "baud = 57600"))
    assert "baud = 57600" in p57.read_text()
    empty = tmp_path / "empty.toml"
    empty.write_text('name = "empty"\n')
    cases = {
        "board": (["board", "--check", "--json", "--elf", str(elf)],
                  ["board", "--check", "--json", "--elf", str(elf), "--profile", str(p57)], 1),
        "sim": (["sim", "--json", "--duration", "2"], ["sim", "--json", "--duration", "2", "--profile", "nope"], 2),
        "verify": (["verify", "--json", "--steps", "200"], ["verify", "--json", "--profile", "nope"], 2),
        "sweep": (["sweep", "--json", "--n", "2", "--controllers", "abc", "--experiments", "e1", "--workers", "1",
                   "--no-report", "--out", str(tmp_path / "s1")],
                  ["sweep", "--json", "--plants", str(empty), "--n", "2", "--out", str(tmp_path / "s2")], 2),
        "calibrate": (["calibrate", "--json", "--plant", "paper_vehicle", "--out", str(tmp_path / "c1")],
                      ["calibrate", "--json", "--plant", "nope", "--out", str(tmp_path / "c2")], 2),
    }
    for name, (ok, bad, code) in cases.items():
        rc, out, err = run(capsys, ok)
        assert rc == 0, (name, err)
        assert isinstance(one_document(out), dict), name
        rc, out, err = run(capsys, bad)
        assert rc == code, (name, err)
        assert out == "" or isinstance(one_document(out), dict), (name, out)
        assert err.strip(), name
    # the board's failure: its figures on stdout, the figure outside the profile's values on stderr
    rc, out, err = run(capsys, cases["board"][1])
    assert one_document(out)["uart_baud"] == 9600.0 and "board: uart_baud" in err


def one_line(err: str) -> str:
    lines = [x for x in err.splitlines() if x.strip()]
    assert len(lines) == 1, err
    return lines[0]


def test_bad_elf_files_one_line_exit_2(capsys, tmp_path, elf, bad_files):
    for f in (bad_files, garbage_after_header(elf, tmp_path)):
        for argv in (["board", "--elf", str(f)], ["board", "--check", "--json", "--elf", str(f)],
                     ["sim", "--controller", "elf", "--elf", str(f), "--duration", "1"]):
            rc, out, err = run(capsys, argv)
            assert rc == 2 and out == "", argv
            assert "not a readable ELF image" in one_line(err) and "Traceback" not in err


def test_sweep_bad_inputs_one_line_exit_2_nothing_left(capsys, tmp_path):
    empty = tmp_path / "empty.toml"
    empty.write_text('name = "empty"\n')
    nothing = tmp_path / "nothing.toml"
    nothing.write_text("")
    impossible = tmp_path / "impossible.toml"   # a dead-zone far outside the thruster's range: no valid plant
    impossible.write_text('name = "x"\n[thruster]\ndeadzone_us = [{uniform = [-56.0, -24.0]}, {uniform = [400, 500]}]\n')
    for dist, needle in ((empty, "no plant quantities"), (nothing, "no plant quantities"), (impossible, "invalid")):
        out_dir = tmp_path / f"out_{dist.stem}"
        rc, out, err = run(capsys, ["sweep", "--plants", str(dist), "--n", "2", "--out", str(out_dir), "--workers", "1",
                                    "--controllers", "abc", "--experiments", "e1"])
        assert rc == 2 and needle in one_line(err) and not out_dir.exists(), dist.stem
    # a scheduler address nobody listens on (port 1 of this host)
    out_dir = tmp_path / "out_dask"
    rc, out, err = run(capsys, ["sweep", "--n", "2", "--out", str(out_dir), "--dask", "tcp://127.0.0.1:1",
                                "--controllers", "abc", "--experiments", "e1"])
    assert rc == 2 and "no scheduler answered" in one_line(err) and not out_dir.exists()
    # an empty directory given as --out stays empty
    out_dir.mkdir()
    rc, out, err = run(capsys, ["sweep", "--n", "2", "--out", str(out_dir), "--dask", "tcp://127.0.0.1:1",
                                "--controllers", "abc", "--experiments", "e1"])
    assert rc == 2 and list(out_dir.iterdir()) == []

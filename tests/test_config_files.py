"""Every file a user can point at is read with one clear line and exit 2 for whatever is
wrong with it (issue: links that trust no one, item 6): through the real CLI."""

from __future__ import annotations

import os

import pytest

from tests.helpers import case1, run_cli, write_yaml


def _one_line_exit_2(r, *words):
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.stderr, r.stderr
    for w in words:
        assert w in lines[0], lines[0]


def _billion_laughs() -> str:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i in range(1, 9):
        prev, cur = chr(ord("a") + i - 1), chr(ord("a") + i)
        lines.append(f"{cur}: &{cur} [{', '.join(['*' + prev] * 9)}]")
    return "\n".join(lines) + "\n"


BAD = {
    "binary": (b"beacons: []\n\x00\x01\x02", "binary"),
    "not_utf8": (b"beacons: [caf\xe9]\n", "not UTF-8"),
    "laughs": (_billion_laughs().encode(), "expands to more than"),
    "deep": (b"[" * 20000 + b"]" * 20000, "nest"),  # libyaml: "nesting depth"
    "not_yaml": (b"beacons: [1, 2\n", "not valid YAML"),
    "many_digits": (b"beacons: [" + b"1" * 5000 + b"]\n", "not valid YAML"),  # int() refuses
}


@pytest.mark.parametrize("case", list(BAD))
def test_a_bad_scenario_file_is_one_line_and_exit_2(tmp_path, case):
    data, words = BAD[case]
    p = tmp_path / "s.yaml"
    p.write_bytes(data)
    _one_line_exit_2(run_cli("plan", str(p), timeout=60), "s.yaml", words)


def test_missing_directory_fifo_and_huge_files(tmp_path):
    _one_line_exit_2(run_cli("plan", str(tmp_path / "none.yaml")), "no such file")
    _one_line_exit_2(run_cli("plan", str(tmp_path)), "is a directory")
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    _one_line_exit_2(run_cli("plan", str(fifo), timeout=20), "not a regular file")
    huge = tmp_path / "huge.yaml"
    with huge.open("wb") as f:
        f.truncate(5 * 1024 * 1024)
    _one_line_exit_2(run_cli("plan", str(huge)), "bytes, more than")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads any file")
def test_an_unreadable_file(tmp_path):
    p = write_yaml(tmp_path, case1())
    p.chmod(0)
    _one_line_exit_2(run_cli("plan", str(p)), "permission denied")


def test_numbers_too_large_for_a_float(tmp_path):
    doc = case1()
    doc["vehicle"]["speed_m_s"] = "__INF__"
    p = write_yaml(tmp_path, doc)
    text = p.read_text().replace("'__INF__'", "__INF__")
    # YAML 1.1 reads 1e999 as a string (its exponent needs a sign), 1.0e+999 as inf
    p.write_text(text.replace("__INF__", "1e999"))
    _one_line_exit_2(run_cli("plan", str(p)), "vehicle.speed_m_s", "must be a number")
    p.write_text(text.replace("__INF__", "1.0e+999"))
    _one_line_exit_2(run_cli("plan", str(p)), "vehicle.speed_m_s", "finite")
    p.write_text(text.replace("__INF__", "1" + "0" * 400))
    _one_line_exit_2(run_cli("plan", str(p)), "vehicle.speed_m_s", "too large")


def test_signing_key_files(tmp_path):
    key = tmp_path / "k.key"
    key.write_text("00" * 32)
    key.chmod(0o644)
    doc = case1(mavlink={"signing_key_file": "k.key"})
    p = write_yaml(tmp_path, doc)
    _one_line_exit_2(run_cli("simulate", str(p)), "k.key", "chmod 600")
    key.chmod(0o600)
    key.write_text("00" * 31)
    _one_line_exit_2(run_cli("simulate", str(p)), "32-byte key")
    assert "00" * 31 not in run_cli("simulate", str(p)).stderr


def test_outputs_are_checked_before_the_flight(tmp_path):
    p = write_yaml(tmp_path, case1())
    _one_line_exit_2(run_cli("simulate", str(p), "--truth", str(tmp_path)), "--truth",
                     "directory")
    _one_line_exit_2(run_cli("simulate", str(p), "--truth", str(tmp_path / "no" / "t.csv")),
                     "does not exist")


# --- the stub's own reading (sitl-stub CONFIG; it shares no code with the companion) -------
def _stub(*args: str, timeout: float = 30):
    """``sitl-stub ARGS`` for a moment (a file wrongly accepted ends the run, not the test)."""
    return run_cli(*args, "--duration-s", "0.1", module="sitl_stub", timeout=timeout)


def _with_number(tmp_path, where: str, text: str):
    """Case 1 with one number (``vehicle.speed_m_s`` style, or ``beacons[2].north_m``)
    written as ``text`` in the YAML itself."""
    doc = case1()
    node, key = (doc["beacons"][2], "north_m") if where.startswith("beacons") else (
        doc["vehicle"]["start"] if where.startswith("vehicle.start") else doc["vehicle"],
        where.rsplit(".", 1)[1])
    node[key] = "__NUMBER__"
    p = write_yaml(tmp_path, doc, "s.yaml")
    p.write_text(p.read_text().replace("'__NUMBER__'", text))
    return p


STUB_NUMBERS = {                     # the key, as YAML writes the number, what is said
    "inf": ("vehicle.start.north_m", "1.0e+999", "finite"),
    "nan": ("beacons[2].north_m", ".nan", "finite"),
    "text_1e999": ("vehicle.speed_m_s", "1e999", "finite"),   # YAML 1.1: a string
    "big_int": ("vehicle.speed_m_s", "1" + "0" * 400, "finite"),
}


@pytest.mark.parametrize("case", [*BAD, "missing", "directory", "fifo", "huge",
                                  *STUB_NUMBERS])
def test_a_bad_stub_scenario_is_one_line_and_exit_2(tmp_path, case):
    p = tmp_path / "s.yaml"
    words = ["s.yaml"]
    if case in BAD:
        p.write_bytes(BAD[case][0])
        words.append(BAD[case][1])
    elif case == "missing":
        words.append("no such file")
    elif case == "directory":
        p.mkdir()
        words.append("is a directory")
    elif case == "fifo":
        os.mkfifo(p)
        words.append("not a regular file")
    elif case == "huge":                 # the companion's cap, 4 MiB
        with p.open("wb") as f:
            f.truncate(5 * 1024 * 1024)
        words.append("bytes, more than")
    else:
        key, text, said = STUB_NUMBERS[case]
        p = _with_number(tmp_path, key, text)
        words = [key, said]
    _one_line_exit_2(_stub(str(p)), "sitl-stub: error:", *words)


def _key(tmp_path, case: str) -> str:
    """A bad ``sim.signing_key_file`` (the companion's own key is not set)."""
    if case == "dev_zero":                # a device that never ends
        return "/dev/zero"
    k = tmp_path / "k.key"
    if case == "directory":
        k.mkdir()
    elif case == "fifo":
        os.mkfifo(k)
    else:
        k.write_text("00" * (31 if case == "short" else 32))
        k.chmod(0o644 if case == "readable" else 0o600)
    return "k.key"


KEY_CASES = {"readable": "chmod 600", "dev_zero": "not a regular file",
             "directory": "is a directory", "fifo": "not a regular file",
             "short": "32-byte key"}


@pytest.mark.parametrize("case", list(KEY_CASES))
def test_a_bad_sim_signing_key_is_one_line_and_exit_2(tmp_path, case):
    """From the stub itself, and from `simulate`, which starts it: the stub's one line,
    exit 2 (not a wrapped exit 1 after connect_timeout_s)."""
    p = write_yaml(tmp_path, case1(sim={"signing_key_file": _key(tmp_path, case)}))
    _one_line_exit_2(_stub(str(p)), "sim.signing_key_file", KEY_CASES[case])
    r = run_cli("simulate", str(p), timeout=30)
    _one_line_exit_2(r, "sitl-stub: sim.signing_key_file", KEY_CASES[case])
    assert "00" * 31 not in r.stderr


def test_truth_outputs_that_would_block_or_fail(tmp_path):
    p = write_yaml(tmp_path, case1())
    fifo = tmp_path / "truth.csv"
    os.mkfifo(fifo)
    for r in (run_cli("simulate", str(p), "--truth", str(fifo), timeout=30),
              _stub(str(p), "--truth", str(fifo))):
        _one_line_exit_2(r, "--truth", "not a regular file")
    _one_line_exit_2(_stub(str(p), "--truth", str(tmp_path / "no" / "t.csv")), "--truth",
                     "does not exist")


# --- replay / report: the log and the scenario in it ----------------------------------------
def _log_with(tmp_path, text: str):
    from companion.adapters.tlog import TlogWriter

    log = tmp_path / "x.tlog"
    w = TlogWriter(log, print)
    w.scenario(text)
    w.close()
    return log


LOG_CASES = {
    "not_yaml": ("x.tlog (its scenario)", "not valid YAML"),
    "deep": ("x.tlog (its scenario)", "nest"),
    "laughs": ("x.tlog (its scenario)", "expands to more than"),
    "fifo": ("x.tlog", "not a regular file"),
    "directory": ("x.tlog", "is a directory"),
    "missing": ("x.tlog", "no such file"),
}


@pytest.mark.parametrize("command", ["replay", "report"])
@pytest.mark.parametrize("case", list(LOG_CASES))
def test_a_bad_log_is_one_line_and_exit_2(tmp_path, case, command):
    log = tmp_path / "x.tlog"
    if case in ("not_yaml", "deep", "laughs"):
        log = _log_with(tmp_path, BAD[case][0].decode())
    elif case == "fifo":
        os.mkfifo(log)
    elif case == "directory":
        log.mkdir()
    plot = ("--plot", str(tmp_path / "r.png")) if command == "report" else ()
    _one_line_exit_2(run_cli(command, str(log), *plot, timeout=30), *LOG_CASES[case])


# --- beacon-camera: camera.intrinsics_file --------------------------------------------------
CALIB_CASES = {
    "binary": (b"%YAML:1.0\n\x00\x01\x02", "binary"),
    "broken": (b"%YAML:1.0\ncamera_matrix: [1, 2\n", "not valid OpenCV"),
    "nan": (b"%YAML:1.0\ncamera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n"
            b"   data: [ .nan, 0., 320., 0., 600., 240., 0., 0., 1. ]\n", "not finite"),
    "no_matrix": (b"%YAML:1.0\nsomething: 1\n", "3x3 camera_matrix"),
    "not_utf8": (b"%YAML:1.0\ncaf\xe9: 1\n", "not UTF-8"),
    "directory": (None, "is a directory"),
    "fifo": (None, "not a regular file"),
}


@pytest.mark.parametrize("case", list(CALIB_CASES))
def test_a_bad_intrinsics_file_is_one_line_and_exit_2(tmp_path, case):
    pytest.importorskip("cv2")
    data, words = CALIB_CASES[case]
    calib = tmp_path / "calib.yaml"
    if case == "directory":
        calib.mkdir()
    elif case == "fifo":
        os.mkfifo(calib)
    else:
        calib.write_bytes(data)
    p = write_yaml(tmp_path, case1(camera={"intrinsics_file": "calib.yaml"}))
    (tmp_path / "frames").mkdir()
    r = run_cli(str(p), "--source", str(tmp_path / "frames"),
                module="companion.commands.camera_cli", timeout=30)
    _one_line_exit_2(r, "camera.intrinsics_file", "calib.yaml", words)


# --- --plot and figures --out: checked before any work --------------------------------------
@pytest.mark.parametrize("command", ["simulate", "montecarlo", "sweep", "replay", "report"])
@pytest.mark.parametrize("name", ["x.txt", "x", "x.pgf"])
def test_a_plot_matplotlib_cannot_write_is_refused_first(tmp_path, command, name):
    pytest.importorskip("matplotlib")
    p = write_yaml(tmp_path, case1())
    first = {"simulate": [str(p)], "montecarlo": [str(p), "--runs", "100000"],
             "sweep": [str(p), "--param", "guidance.fov_deg=60:70:5", "--runs", "100000"],
             "replay": [str(tmp_path / "none.tlog")],
             "report": [str(tmp_path / "none.tlog")]}[command]
    r = run_cli(command, *first, "--plot", str(tmp_path / name), timeout=60)
    _one_line_exit_2(r, "--plot", "must end in", ".png")
    assert not r.stdout
    assert not (tmp_path / name).exists()


def test_figures_out_must_be_a_folder(tmp_path):
    pytest.importorskip("matplotlib")
    f = tmp_path / "a_file"
    f.write_text("")
    _one_line_exit_2(run_cli("figures", "--out", str(f), timeout=60), "--out",
                     "not a directory")
    _one_line_exit_2(run_cli("figures", "--out", str(f / "below"), timeout=60), "--out",
                     "cannot be made")

"""Bad input on every command: exit status 2, an error line naming the option or file and
what was expected, never a traceback (`diwbench.cli.main` in-process, so each case is fast).

`diwbench print` has its own tests (tests/test_printer.py)."""

import pytest

from diwbench.cli import main

T = "Outline-Tiny-v0"
EV = ["--task", T, "--policy", "baseline"]

CASES = [
    # demo
    (["demo", "--side", "abc"], "--side"), (["demo", "--side", "-1"], "--side"), (["demo", "--feed", "nan"], "--feed"),
    (["demo", "--settle", "-2"], "--settle"), (["demo", "--flow", "-1"], "--flow"), (["demo", "--pool", "0"], "pool_size"),
    (["demo", "--material", "plastic"], "material"), (["demo", "--bed-cells", "3"], "bed_cells"),
    # tasks
    (["tasks", "a", "b"], "unrecognized arguments: b"),
    # slice
    (["slice"], "FILE_OR_SHAPE"), (["slice", "square", "--height", "x"], "--height"),
    (["slice", "/no/such.stl"], "/no/such.stl: no such file"), (["slice", "square", "--resolution", "1e9"], "--resolution"),
    (["slice", "square", "--resolution", "999999"], "resolution"), (["slice", "square", "--join", "bevel"], "--join"),
    (["slice", "square", "--rotate", "1,2"], "--rotate"), (["slice", "square", "--difficulty", "3"], "difficulty"),
    (["slice", "square", "--infill-angle", "inf"], "infill_angle_deg"), (["slice", "square", "--scale", "0"], "slice_scale"),
    (["slice", "square", "--seed", "x"], "--seed"), (["slice", "{tmp}/text.mcap"], "text.mcap: not a mesh file"),
    (["slice", "square", "--bead-width", "0"], "bead_width_mm"),
    # run
    (["run"], "--task"), (["run", "--task", "Nope-v0"], "unknown task id 'Nope-v0'"),
    (["run", "--task", T, "--max-steps", "-5"], "--max-steps"), (["run", "--task", T, "--max-steps", "abc"], "--max-steps"),
    (["run", "--task", T, "--max-steps", "0"], "--max-steps"),
    (["run", "--task", T, "--slice", "99"], "--slice"), (["run", "--task", T, "--slice", "-1"], "--slice"),
    (["run", "--task", T, "--slice", "one"], "--slice"), (["run", "--task", T, "--seed", "-1"], "--seed"),
    (["run", "--task", T, "--policy", "constant:fast"], "constant:fast"),
    (["run", "--task", T, "--policy", "/no/such/dir"], "/no/such/dir"),
    (["run", "--task", T, "--policy", "width-feedback:abc"], "width-feedback:abc"),
    (["run", "--task", T, "--policy", "planner:2"], "planner takes no arguments; expected baseline"),
    (["run", "--task", T, "--policy", "flow-oracle:x"], "expected flow-oracle:SPEED_MM_S"),
    (["run", "--task", T, "--policy", "nonsense"], "nonsense"), (["run", "--task", T, "--split", "weird"], "split"),
    (["run", "--task", T, "--video", "out.avi"], "--video"), (["run", "--task", T, "--log", "out.txt"], "--log"),
    (["run", "--task", T, "--log", "{tmp}/text.mcap"], "text.mcap: a file exists there already"),
    (["run", "--task", T, "--log", "{tmp}/dir.mcap"], "dir.mcap: is a folder"),
    (["run", "--task", T, "--policy", "{tmp}/run_config"], "run_config/config.json: not valid JSON"),
    (["run", "--task", T, "--policy", "{tmp}/run_network"], "ppo_network_config.json: not valid JSON"),
    (["run", "--task", T, "--policy", "{tmp}/run_empty"], "run_empty/checkpoints/0: not a Brax PPO checkpoint"),
    # evaluate and compare
    (["evaluate", "--task", "Nope-v0", "--policy", "baseline"], "unknown task id 'Nope-v0'"),
    (["evaluate", *EV, "--slices", "-3"], "--slices"), (["evaluate", *EV, "--slices", "0"], "--slices"),
    (["evaluate", *EV, "--seeds", "a,b"], "--seeds"), (["evaluate", *EV, "--seed", "x"], "--seed"),
    (["evaluate", *EV, "--env", "noise"], "--env"), (["evaluate", *EV, "--env", "noise=abc"], "override noise"),
    (["evaluate", *EV, "--env", "bogus=1"], "unknown override 'bogus'"),
    (["evaluate", *EV, "--env", "episode_limit=ten"], "override episode_limit"),
    (["evaluate", *EV, "--env", "observe_action=maybe"], "override observe_action"),
    (["evaluate", *EV, "--split", "weird"], "split"),
    (["evaluate", "--task", T, "--policy", "{tmp}/run_config"], "run_config/config.json: not valid JSON"),
    (["evaluate", "--task", T], "--policy"),
    (["compare", *EV, "--reference", "constant:x"], "constant:x"),
    (["compare", *EV, "--env", "pool_size=1.5"], "override pool_size"),
    # export
    (["export", "--checkpoint", "/no/such"], "/no/such"),
    (["export", "--checkpoint", "{tmp}/run_config"], "run_config/config.json: not valid JSON"),
    (["export", "--checkpoint", "{tmp}/run_network"], "ppo_network_config.json: not valid JSON"),
    (["export", "--checkpoint", "{tmp}/run_empty"], "its parameters cannot be read"),
    # calibrate
    (["calibrate", "--task", "Nope-v0"], "unknown task id 'Nope-v0'"), (["calibrate", "--task", T, "--speeds", "abc"], "--speeds"),
    (["calibrate", "--task", T, "--speeds", "-1"], "feed must be a positive speed"),
    # noise-fit
    (["noise-fit", "--csv", "/no/such.csv"], "--csv /no/such.csv: no such file"), (["noise-fit", "--order", "0"], "--order"),
    (["noise-fit", "--order", "abc"], "--order"), (["noise-fit", "--csv", "{tmp}/bad.csv"], "bad.csv: missing column"),
    (["noise-fit", "--reference-px", "-1"], "--reference-px"), (["noise-fit", "--sample-spacing-mm", "0"], "--sample-spacing-mm"),
    (["noise-fit", "--white-ratio", "nan"], "--white-ratio"),
    # log
    (["log", "/no/such.mcap"], "/no/such.mcap: no such file"), (["log", "{tmp}/text.mcap"], "text.mcap: not an MCAP file"),
    (["log", "{tmp}/magic.mcap"], "magic.mcap: not a diwbench print log"), (["log", "--recover", "a"], "--recover"),
    (["log", "--recover", "{tmp}/text.mcap", "{tmp}/out.mcap"], "text.mcap: not an MCAP file"),
    (["log", "{tmp}/text.mcap", "--recover", "{tmp}/magic.mcap", "{tmp}/out.mcap"], "not both"),
    # replay
    (["replay", "/no/such.mcap"], "/no/such.mcap: no such file"), (["replay", "{tmp}/text.mcap", "--noise", "loud"], "--noise"),
    (["replay", "{tmp}/magic.mcap"], "magic.mcap: not a diwbench print log"),
    # bench
    (["bench", "nope"], "invalid choice: 'nope'"), (["bench", "slice", "--resolution", "x"], "--resolution"),
    (["bench", "env", "--task", "Nope-v0"], "unknown task id 'Nope-v0'"),
    (["bench", "policy", "--checkpoint", "/no/such"], "/no/such"),
    (["bench", "closed-loop", "--task", "Nope-v0"], "unknown task id 'Nope-v0'"),
    # camera
    (["camera"], "ACTION"), (["camera", "calibrate", "--task", T], "--out"),
    (["camera", "calibrate", "--task", T, "--out", "{tmp}/cam.json"], "--board-frame IMG"),
    (["camera", "calibrate", "--task", T, "--board-frame", "/no/such.png", "--out", "{tmp}/cam.json"],
     "--board-frame IMG (a frame of the board on the bed) /no/such.png: no such file"),
    (["camera", "calibrate", "--task", T, "--board-frame", "{tmp}/text.mcap", "--out", "{tmp}/cam.json"],
     "OpenCV cannot read it as an image"),
    (["camera", "calibrate", "--task", T, "--virtual", "virtual://?tilt_deg=x", "--out", "{tmp}/cam.json"], "not a number"),
    (["camera", "calibrate", "--task", T, "--virtual", "virtual://", "--square-mm", "0.5", "--marker-mm", "0.6",
      "--out", "{tmp}/cam.json"], "marker_mm (0.6) must be smaller than square_mm (0.5)"),
    (["camera", "calibrate", "--task", T, "--virtual", "virtual://", "--origin-mm", "40,40", "--out", "{tmp}/cam.json"],
     "found 0 corners"),
    (["camera", "calibrate", "--bed-mm", "6", "--out", "{tmp}/cam.json"], "give --task TASK"),
    (["camera", "calibrate", "--task", T, "--virtual", "virtual://", "--squares", "5", "--out", "{tmp}/cam.json"],
     "--squares must be COLS,ROWS"),
    (["camera", "check", "/no/such.json", "--frame", "x.png"], "camera calibration /no/such.json: no such file"),
    (["camera", "show", "{tmp}/text.mcap", "--png", "{tmp}/o.png"], "not valid JSON"),
    (["camera", "board", "--task", T, "--out", "{tmp}/b.png", "--dictionary", "DICT_1X1"], "DICT_1X1"),
    # the command itself
    (["nocommand"], "unknown command 'nocommand'"),
]


@pytest.fixture(scope="module")
def bad_files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bad_inputs")
    (tmp / "text.mcap").write_text("hello")
    (tmp / "magic.mcap").write_bytes(b"\x89MCAP0\r\n")
    (tmp / "dir.mcap").mkdir()
    (tmp / "bad.csv").write_text("a,b\n1,2,3\nx\n")
    for name, config, network in (("run_config", '{"hyperparameters": ', "{}"),
                                  ("run_network", '{"hyperparameters": {}}', "{broken"),
                                  ("run_empty", '{"hyperparameters": {}}', "{}")):
        (tmp / name / "checkpoints" / "0").mkdir(parents=True)
        (tmp / name / "config.json").write_text(config)
        (tmp / name / "checkpoints" / "0" / "ppo_network_config.json").write_text(network)
    return tmp


@pytest.mark.parametrize("argv, needle", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_bad_input_exits_2_with_one_error_line_naming_it(argv, needle, bad_files, capsys, monkeypatch):
    monkeypatch.setenv("DIWBENCH_CACHE", str(bad_files / "cache"))  # nothing a case writes reaches the user's cache
    argv = [a.replace("{tmp}", str(bad_files)) for a in argv]
    needle = needle.replace("{tmp}", str(bad_files))
    try:
        rc = main(argv)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    out, err = capsys.readouterr()
    lines = [line for line in err.splitlines() if line.strip()]
    assert rc == 2, err
    assert "Traceback" not in err and out == ""
    assert lines and lines[-1].startswith("diwbench") and needle in lines[-1], err
    # one error line: argparse prints its usage first, the commands only the line
    assert sum("error" in line.lower() or line.startswith("diwbench") for line in lines) == 1, err

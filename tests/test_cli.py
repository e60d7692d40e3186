"""The ``vo-env`` command and the thin scripts that share its sub-commands' flags."""

import json
import re
import subprocess
import sys
from importlib.metadata import entry_points
from pathlib import Path

import pytest

from baselines.lab.cli import COMMANDS, main

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = {"run": "run", "evaluate": "evaluate", "train": "train", "compare": "compare",
           "benchmark": "benchmark", "reproduce": "reproduce_paper", "stress": "stress",
           "shortfall": "shortfall"}  # fmt: skip


def vo_env(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    """``vo-env ARGS`` as a user runs it (the module the console script calls), in ``cwd``."""
    return subprocess.run([sys.executable, "-m", "baselines.lab.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=120)  # fmt: skip


def test_console_script_is_declared():
    (ep,) = [e for e in entry_points(group="console_scripts") if e.name == "vo-env"]
    assert ep.value == "baselines.lab.cli:main"


def test_help_lists_every_sub_command(tmp_path):
    proc = vo_env("--help", cwd=tmp_path)
    assert proc.returncode == 0
    listed = re.findall(r"^    (\w+)\s", proc.stdout, flags=re.M)
    assert listed == list(COMMANDS) == ["run", "evaluate", "train", "compare", "reproduce", "benchmark",
                                        "stress", "shortfall", "scenarios", "migrate"]  # fmt: skip


@pytest.mark.parametrize("argv", [[], ["teleport"], ["--bogus"]])
def test_usage_errors_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    assert "usage: vo-env" in capsys.readouterr().err


@pytest.mark.parametrize("name", list(SCRIPTS))
def test_each_sub_command_has_the_flags_of_its_script(name, tmp_path):
    ours = vo_env(name, "--help", cwd=tmp_path)
    script = subprocess.run([sys.executable, str(ROOT / "scripts" / f"{SCRIPTS[name]}.py"), "--help"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=120)  # fmt: skip
    assert ours.returncode == 0 and script.returncode == 0, ours.stderr + script.stderr
    assert ours.stdout.startswith(f"usage: vo-env {name} ")

    def flags(text: str) -> list[str]:
        return sorted(set(re.findall(r"(?<![\w-])--[a-z][\w-]*", text)))

    assert flags(ours.stdout) == flags(script.stdout) and flags(ours.stdout)


def test_scripts_are_thin_and_leave_sys_path_alone():
    for path in (ROOT / "scripts").glob("*.py"):
        text = path.read_text()
        assert "sys.path" not in text, path
        assert len(text.splitlines()) <= 20, path


def test_scenarios_lists_scenes_ids_and_shipped_files(tmp_path):
    proc = vo_env("scenarios", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^  paper4\s+12\s+0\s+300\s+vo_env/paper4-v0$", proc.stdout, flags=re.M)
    assert re.search(r"^  crossing\.yaml\s+2\s+1\s+300\s+two agents crossing", proc.stdout, flags=re.M)


def test_evaluate_from_another_directory_on_a_shipped_scenario_file(tmp_path):
    out = tmp_path / "eval.json"
    proc = vo_env("evaluate", "--policy", "goal", "--scenario-file", "crossing.yaml", "--episodes", "2",
                  "--max-steps", "20", "--json", str(out), "--quiet", cwd=tmp_path)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(out.read_text())["summary"]
    assert summary["episodes"] == 2
    for key in ("success_rate", "goal_rate", "collision_rate", "min_distance", "mean_min_distance",
                "mean_time_to_goal", "solve_ms_median"):  # fmt: skip
        assert key in summary
    assert summary["goal_rate"] == 0.0  # 20 steps (1 s) cannot cover the 8 m of the crossing


def test_a_missing_extra_is_named_before_anything_runs(monkeypatch, capsys):
    import baselines.lab.cli as cli

    real = cli.importlib.util.find_spec
    monkeypatch.setattr(cli.importlib.util, "find_spec", lambda m: None if m == "tqdm" else real(m))
    assert main(["evaluate", "--policy", "goal"]) == 2
    assert capsys.readouterr().err == (
        'vo-env evaluate: error: needs tqdm, not installed here: pip install "vo-env[lab]"\n'
    )
    assert main(["scenarios"]) == 0  # needs no extra


def test_a_command_module_that_fails_to_import_is_reported(monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "baselines.lab.commands.train", None)
    assert main(["train", "--help"]) == 2
    assert 'pip install "vo-env[rl]"' in capsys.readouterr().err


def test_readme_commands_use_real_sub_commands_and_flags(tmp_path):
    """Every ``vo-env X --flag`` in the README's shell blocks names a sub-command and its flags."""
    readme = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```bash\n(.*?)```", readme, flags=re.S)
    lines = " ".join(blocks).replace("\\\n", " ").splitlines()
    used: dict[str, set[str]] = {}
    for line in lines:
        for m in re.finditer(r"vo-env (\w+)([^#\n]*)", line):
            used.setdefault(m.group(1), set()).update(re.findall(r"(?<![\w-])--[a-z][\w-]*", m.group(2)))
    assert {"run", "evaluate", "train", "compare"} <= set(used)
    for name, flags in used.items():
        assert name in COMMANDS, name
        helptext = vo_env(name, "--help", cwd=tmp_path).stdout
        assert flags <= set(re.findall(r"--[a-z][\w-]*", helptext)), (name, flags)

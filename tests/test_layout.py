"""Package boundaries of ARCHITECTURE.md: agent/ imports nothing from sim/, coordinator/ or
deploy/; and the repository's text narrates no work history."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def imported_packages(folder: Path) -> set[str]:
    names = set()
    for path in folder.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module.split(".")[0])
    return names


def test_agent_is_self_contained():
    assert not imported_packages(REPO / "agent") & {"sim", "coordinator", "deploy"}


def test_every_module_opens_with_a_docstring():
    for pkg in ("agent", "coordinator", "sim", "deploy"):
        for path in (REPO / pkg).rglob("*.py"):
            assert ast.get_docstring(ast.parse(path.read_text())), f"{path} has no docstring"


def test_the_run_processes_do_not_load_the_heavy_libraries():
    """Router, coordinator, radio and agent loop are separate interpreters: each of torch,
    scipy, filterpy, numba or matplotlib imported at their start costs every one of them 25 to
    100 MB (the fork server loads torch and numba once, for all the agents)."""
    import subprocess
    import sys

    code = (
        "import sys, deploy.cli, deploy.roles, agent.lockstep, agent.realtime, sim.radio,"
        " coordinator.injector;"
        "heavy = {'torch', 'scipy', 'filterpy', 'numba', 'matplotlib'};"
        "print(sorted(heavy & {m.split('.')[0] for m in sys.modules}))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


@pytest.mark.parametrize("estimator", ["measured", "kalman"])
def test_the_fork_server_loads_the_kalman_filter_once_for_its_agents(estimator):
    """With velocity from a Kalman filter, the fork server loads filterpy (and scipy) as it
    warms up, before it forks: each of 12 agents loading its own copy cost 2 s of CPU apiece
    and, in realtime, 0-25 missed commands a run (none since; docs/runtime_performance.md)."""
    import subprocess
    import sys

    code = (
        "import sys; from agent import policy; from deploy import roles;"
        "from sim.scenario import Scenario; from sim.spec import RunSpec;"
        "pol = policy.load(policy.shipped_path(2), dim=2);"
        f"spec = RunSpec(Scenario(4, 2), 10, str(policy.shipped_path(2)), estimator='{estimator}');"
        "roles._warm_up(spec, pol);"
        "print('filterpy' in {m.split('.')[0] for m in sys.modules})"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == str(estimator == "kalman")


def _tracked_text_files() -> list[Path]:
    import subprocess

    try:
        listed = subprocess.run(
            ["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True, timeout=30
        ).stdout.split()
    except (OSError, subprocess.SubprocessError):  # not a git checkout: the tree as it is
        listed = [str(p.relative_to(REPO)) for p in REPO.rglob("*") if ".venv" not in p.parts]
    text = {".py", ".md", ".toml", ".json", ".jsonl", ".txt", ".cfg", ".ini", ".yml", ".yaml"}
    return [
        REPO / name
        for name in listed
        if (Path(name).suffix in text or Path(name).name in ("Makefile", "run"))
        and (REPO / name).is_file()
    ]


def test_no_text_narrates_the_project_s_work_history_or_points_outside_the_repository():
    """Docs and comments describe the present; the history is in git. And the product needs
    nothing beside its own checkout (the paper's inits ship in sim/data)."""
    import re

    history = re.compile(r"\bsession\s+[0-9]+", re.IGNORECASE)
    outside = re.compile(re.escape("..") + r"/shared\b")
    found = []
    for path in _tracked_text_files():
        for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            if history.search(line) or outside.search(line):
                found.append(f"{path.relative_to(REPO)}:{number}: {line.strip()[:80]}")
    assert found == [], "\n".join(found)


def test_no_module_of_the_product_exceeds_700_lines():
    for pkg in ("agent", "coordinator", "sim", "deploy"):
        for path in (REPO / pkg).rglob("*.py"):
            lines = len(path.read_text().splitlines())
            assert lines <= 700, f"{path.relative_to(REPO)} has {lines} lines"

"""Package boundaries of DESIGN.md: agent/ imports nothing from sim/, coordinator/ or deploy/."""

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

"""The shared test harness: ROS isolation for the whole session and per-test fixtures.

Session (set before collection, restored at the end):
    ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, RMW_IMPLEMENTATION=rmw_fastrtps_cpp, ROS_HOME in a temporary
    directory, AMENT_PREFIX_PATH starting with sys.prefix (the venv holding the ROS wheels and our
    packages), and a session ROS_DOMAIN_ID leased with a lock file so concurrent pytest sessions on
    the machine never share a domain.

Fixtures (function scope):
    ``ros_domain``   a fresh leased domain for this test: a :class:`rosutil.RosEnv` (a full environment
                     dict for subprocesses, ``.domain_id``); ROS_DOMAIN_ID is also set in os.environ
                     for the test and restored afterwards.
    ``ros_context``  a :class:`rosutil.RosTestContext` on that domain: a private, initialised
                     ``rclpy.context.Context`` (``.context``), an executor, ``.node(name)``,
                     ``.add(node)``, ``.spin_until(pred, timeout)``, ``.spin_for(s)``,
                     ``.depend_on(processes)`` (later waits stop at once when one of them exits
                     unbidden); everything is destroyed and the context shut down after the test.
                     A rig is started through :class:`rosutil.RigReadiness` (the launcher's rule).
    ``processes``    a :class:`rosutil.ProcessLauncher` on that domain: ``processes.start('plant_node',
                     *args)`` runs a console script of the venv in its own process group with its
                     output in files under tmp_path; at the end every process is stopped (SIGINT,
                     SIGTERM, SIGKILL), any descendant still running is killed and fails the test, and
                     a failing test's report carries each process's command, exit status and output.

Tests using ``ros_domain``/``ros_context``/``processes`` are marked ``ros`` automatically, those using
``processes`` also ``multiprocess``; mark ``slow`` yourself.
"""
from __future__ import annotations

import os
import shutil
import signal
import tempfile

import pytest
import rosutil

_ROS_FIXTURES = frozenset({'ros_domain', 'ros_context', 'processes'})
_SESSION_KEY = pytest.StashKey[dict]()
_LAUNCHER_KEY = pytest.StashKey[rosutil.ProcessLauncher]()


def _require_rclpy() -> None:
    """Skip without rclpy, unless the run promised ROS (``make test`` sets FLM_TEST_REQUIRE_ROS=1)."""
    try:
        import rclpy  # noqa: F401
    except ImportError as exc:
        rosutil.skip_or_fail(f'rclpy is not importable here ({exc})')


def _apply_environ(env: dict[str, str]) -> dict[str, str | None]:
    """Make os.environ equal to *env*; return what to restore."""
    saved: dict[str, str | None] = {}
    for name in set(os.environ) | set(env):
        old = os.environ.get(name)
        if old != env.get(name):
            saved[name] = old
            if name in env:
                os.environ[name] = env[name]
            else:
                del os.environ[name]
    return saved


def _restore_environ(saved: dict[str, str | None]) -> None:
    for name, value in saved.items():
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value


def pytest_configure(config: pytest.Config) -> None:
    # A suite started in the background (a CI script's `make test &`, nohup) inherits SIGINT
    # ignored, and Python then installs no handler of its own: the tests that interrupt this
    # process or its children would see nothing happen. Run as from a terminal.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    lease = rosutil.acquire_domain()
    ros_home = tempfile.mkdtemp(prefix='flm-ros-home-')
    saved = _apply_environ(rosutil.isolation_environ(os.environ, lease.domain_id, ros_home))
    config.stash[_SESSION_KEY] = {'lease': lease, 'ros_home': ros_home, 'saved': saved}


def pytest_unconfigure(config: pytest.Config) -> None:
    session = config.stash.get(_SESSION_KEY, None)
    if session is None:
        return
    _restore_environ(session['saved'])
    session['lease'].release()
    shutil.rmtree(session['ros_home'], ignore_errors=True)


def pytest_report_header(config: pytest.Config) -> str:
    session = config.stash.get(_SESSION_KEY, None)
    if session is None:
        return ''
    return (f"ROS: session ROS_DOMAIN_ID={session['lease'].domain_id}, "
            f"RMW_IMPLEMENTATION={os.environ['RMW_IMPLEMENTATION']}, "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE={os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE']}, "
            f"ROS_HOME={session['ros_home']}")


#: Fixture scopes shared by the tests of one file: those tests run on one xdist worker.
_FILE_SCOPES = frozenset({'module', 'package', 'class'})


def _shares_a_file_fixture(item: pytest.Item) -> bool:
    info = getattr(item, '_fixtureinfo', None)
    defs = info.name2fixturedefs.values() if info is not None else ()
    return any(fixture.scope in _FILE_SCOPES for chain in defs for fixture in chain)


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        names = set(getattr(item, 'fixturenames', ()))
        if names & _ROS_FIXTURES:
            item.add_marker(pytest.mark.ros)
        if 'processes' in names:
            item.add_marker(pytest.mark.multiprocess)
        # Under `make test`'s `--dist loadgroup` the tests that share a module fixture (a built
        # wheel set, a colcon install, a rig, a tuned front) go to one worker, which builds it
        # once; spread over both, each worker built its own (the wheels took 17 s twice).
        if _shares_a_file_fixture(item):
            item.add_marker(pytest.mark.xdist_group(item.path.relative_to(item.config.rootpath).as_posix()))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    report = yield
    launcher = item.stash.get(_LAUNCHER_KEY, None)
    if launcher is not None and report.failed and report.when in ('setup', 'call') and launcher.processes:
        report.sections.append(('processes started by this test', launcher.describe()))
    return report


@pytest.fixture
def ros_domain(monkeypatch: pytest.MonkeyPatch) -> rosutil.RosEnv:
    """A fresh ROS domain for this test: the subprocess environment (ROS_DOMAIN_ID set in os.environ too)."""
    with rosutil.acquire_domain() as lease:
        monkeypatch.setenv('ROS_DOMAIN_ID', str(lease.domain_id))
        env = rosutil.RosEnv(rosutil.isolation_environ(os.environ, lease.domain_id))
        yield env
        # monkeypatch restores os.environ after this teardown; release only once we are done with it.


@pytest.fixture
def ros_context(ros_domain: rosutil.RosEnv) -> rosutil.RosTestContext:
    """A private, initialised rclpy context on this test's domain, with an executor and node tracking."""
    _require_rclpy()
    with rosutil.private_context(ros_domain.domain_id) as context:
        ros = rosutil.RosTestContext(context, ros_domain)
        try:
            yield ros
        finally:
            ros.close()


@pytest.fixture
def processes(request: pytest.FixtureRequest, ros_domain: rosutil.RosEnv,
              tmp_path) -> rosutil.ProcessLauncher:
    """Start console scripts on this test's domain; all of them are dead when the test ends."""
    launcher = rosutil.ProcessLauncher(tmp_path / 'processes', env=ros_domain)
    request.node.stash[_LAUNCHER_KEY] = launcher
    try:
        yield launcher
    finally:
        leftovers = launcher.close()
    if leftovers:
        pytest.fail('processes still running after the processes they belong to were stopped '
                    '(killed now):\n  ' + '\n  '.join(leftovers) + '\n\n' + launcher.describe(),
                    pytrace=False)

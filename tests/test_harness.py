"""The shared harness itself (tests/conftest.py, tests/rosutil.py): domains, contexts, processes."""

from __future__ import annotations

import fcntl
import os
import signal
import subprocess
import sys
import textwrap

import pytest
import rosutil

from flm_bringup import processes

# --------------------------------------------------------------------------------------------------
# Domain leases
# --------------------------------------------------------------------------------------------------


def test_pool_skips_reserved_ids_and_zero():
    assert 0 not in rosutil.DOMAIN_IDS
    assert not set(range(100, 110)) & set(rosutil.DOMAIN_IDS)
    assert min(rosutil.DOMAIN_IDS) == 1 and max(rosutil.DOMAIN_IDS) == 232
    assert len(rosutil.DOMAIN_IDS) == 232 - 10


def test_leases_are_exclusive_within_and_across_processes(tmp_path):
    with rosutil.acquire_domain(ids=[7, 8], lock_dir=tmp_path) as first:
        # Another process cannot take the held id ...
        probe = subprocess.run(
            [sys.executable, '-c', textwrap.dedent(f"""
                import fcntl, os, sys
                fd = os.open({str(first.path)!r}, os.O_RDWR)
                try:
                    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    sys.exit(3)
                sys.exit(0)
            """)], check=False)
        assert probe.returncode == 3
        # ... and this process gets the other one, then nothing.
        with rosutil.acquire_domain(ids=[7, 8], lock_dir=tmp_path) as second:
            assert {first.domain_id, second.domain_id} == {7, 8}
            with pytest.raises(RuntimeError, match='no free ROS_DOMAIN_ID: all 2 candidates'):
                rosutil.acquire_domain(ids=[7, 8], lock_dir=tmp_path)
    assert not first.held


def test_released_id_is_not_handed_out_again_first(tmp_path):
    ids = [20, 21, 22]
    taken = []
    for _ in range(6):
        with rosutil.acquire_domain(ids=ids, lock_dir=tmp_path) as lease:
            taken.append(lease.domain_id)
    # least recently used first: a full cycle before any id repeats
    assert sorted(taken[:3]) == ids
    assert taken[3:] == taken[:3]


def test_lock_file_names_its_holder(tmp_path):
    with rosutil.acquire_domain(ids=[5], lock_dir=tmp_path) as lease:
        assert lease.path.read_text() == f'{os.getpid()}\n'
        fd = os.open(lease.path, os.O_RDWR)
        try:
            with pytest.raises(BlockingIOError):
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        finally:
            os.close(fd)


# --------------------------------------------------------------------------------------------------
# Environment and fixtures
# --------------------------------------------------------------------------------------------------


def test_session_environment_is_isolated():
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert os.environ['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
    assert os.environ['AMENT_PREFIX_PATH'].split(os.pathsep)[0] == sys.prefix
    assert os.path.basename(os.environ['ROS_HOME']).startswith('flm-ros-home-')
    assert int(os.environ['ROS_DOMAIN_ID']) in rosutil.DOMAIN_IDS
    assert 'ROS_LOCALHOST_ONLY' not in os.environ


def test_ros_domain_is_fresh(request):
    session_id = os.environ['ROS_DOMAIN_ID']
    env = request.getfixturevalue('ros_domain')
    assert env.domain_id != int(session_id)
    assert os.environ['ROS_DOMAIN_ID'] == str(env.domain_id) == env['ROS_DOMAIN_ID']
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_ros_fixtures_mark_the_test(ros_domain, request):
    assert 'ros' in request.node.keywords
    assert 'multiprocess' not in request.node.keywords


def test_ros_domain_gives_each_test_its_own_id(ros_domain, request):
    # the lock of this test's id is held: nobody else can lease it meanwhile
    with pytest.raises(RuntimeError):
        rosutil.acquire_domain(ids=[ros_domain.domain_id])


@pytest.mark.parametrize(('params', 'expected'), [
    ({'switching_gain': 5.0}, ['--ros-args', '-p', 'switching_gain:=5.0']),
    ({'gain': 5}, ['--ros-args', '-p', 'gain:=5']),
    ({'on': True, 'off': False}, ['--ros-args', '-p', 'on:=true', '-p', 'off:=false']),
    ({'small': 1e-20, 'big': 1e20}, ['--ros-args', '-p', 'small:=1e-20', '-p', 'big:=1e+20']),
    ({'mode': 'lockstep', 'v': [1.0, 2]}, ['--ros-args', '-p', 'mode:=lockstep', '-p', 'v:=[1.0,2]']),
    ({}, []),
], ids=['float-keeps-point', 'int', 'bool', 'exponent', 'str-and-list', 'nothing'])
def test_ros_param_args(params, expected):
    assert rosutil.ros_param_args(params) == expected


def test_ros_param_args_node_name_remap_and_file():
    assert rosutil.ros_param_args({'rate': 500.0}, node_name='p2', params_file='/x.yaml',
                                  remaps={'flm/state': 'other'}) == [
        '--ros-args', '-r', '__node:=p2', '-r', 'flm/state:=other', '--params-file', '/x.yaml',
        '-p', 'rate:=500.0']


def test_ros_param_args_refuses_non_finite():
    with pytest.raises(ValueError, match='not finite'):
        rosutil.ros_param_args({'gain': float('nan')})


# --------------------------------------------------------------------------------------------------
# In-process rclpy
# --------------------------------------------------------------------------------------------------


def test_private_context_round_trip(ros_context):
    from std_msgs.msg import String

    ros = ros_context
    assert ros.context.get_domain_id() == ros.domain_id == int(os.environ['ROS_DOMAIN_ID'])
    received = []
    talker = ros.node('harness_talker')
    listener = ros.node('harness_listener')
    listener.create_subscription(String, 'harness_chatter', lambda m: received.append(m.data), 10)
    pub = talker.create_publisher(String, 'harness_chatter', 10)

    def heard():
        pub.publish(String(data='hello'))
        return received

    assert ros.spin_until(heard, timeout=30)[0] == 'hello'


def test_spin_until_times_out_with_message(ros_context):
    node = ros_context.node('harness_idle')
    with pytest.raises(rosutil.SpinTimeoutError, match=r'never still false after 0.2 s: nothing came'):
        def never():
            return False
        rosutil.spin_until(node, never, timeout=0.2, message=lambda: 'nothing came')


def test_context_is_shut_down_after_the_test():
    rclpy = pytest.importorskip('rclpy')
    lease = rosutil.acquire_domain()
    try:
        with rosutil.private_context(lease.domain_id) as context:
            assert context.ok()
        assert not context.ok()
        assert rclpy.ok() is False  # the default context was never touched
    finally:
        lease.release()


# --------------------------------------------------------------------------------------------------
# Processes
# --------------------------------------------------------------------------------------------------

_IGNORE = textwrap.dedent("""
    import signal, sys, time
    for name in sys.argv[1:]:
        signal.signal(getattr(signal, name), signal.SIG_IGN)
    print('ready', flush=True)
    time.sleep(120)
""")


# (ignored signals, timeouts of stop(), signals stop() needs, exit status). A signal the child
# ignores gets a short wait (nothing can happen); the one that ends it gets a long one, so a
# loaded machine cannot turn a slow exit into an escalation.
@pytest.mark.parametrize(('ignored', 'timeouts', 'expected_log', 'expected_status'), [
    ([], (60.0, 60.0), ['SIGINT'], -signal.SIGINT),
    (['SIGINT'], (0.2, 60.0), ['SIGINT', 'SIGTERM'], -signal.SIGTERM),
    (['SIGINT', 'SIGTERM'], (0.2, 0.2), ['SIGINT', 'SIGTERM', 'SIGKILL'], -signal.SIGKILL),
], ids=['sigint', 'sigterm', 'sigkill'])
def test_stop_escalates(tmp_path, ignored, timeouts, expected_log, expected_status):
    launcher = rosutil.ProcessLauncher(tmp_path)
    proc = launcher.start(sys.executable, '-c', _IGNORE, *ignored, name='stubborn')
    proc.wait_for_output('ready', timeout=60)  # printed once its handlers are in place
    # an uncaught KeyboardInterrupt makes Python exit through SIGINT (status -2)
    assert proc.stop(sigint_timeout=timeouts[0], sigterm_timeout=timeouts[1]) == expected_status
    assert proc.stop_log == expected_log
    assert launcher.close() == []


_HOG = textwrap.dedent("""
    import time
    block = b'x' * (96 * 2**20)  # written, so resident (a calloc'ed buffer would not be)
    end = time.process_time() + 0.5
    while time.process_time() < end:
        pass
    print('ready', flush=True)
    time.sleep(120)
""")


def test_cpu_time_and_peak_memory_are_the_process_own(tmp_path):
    # The bench's CPU shares and memory figures read these (flm_bringup.processes).
    launcher = rosutil.ProcessLauncher(tmp_path)
    proc = launcher.start(sys.executable, '-c', _HOG, name='hog')
    proc.wait_for_output('ready', timeout=60)
    assert processes.cpu_seconds(proc.pid) >= 0.5
    assert processes.status_kib(proc.pid, 'VmRSS') >= 96 * 1024
    assert proc.stop(sigint_timeout=60.0) == -signal.SIGINT
    assert proc.vmhwm_kib >= 96 * 1024  # read before the SIGINT
    assert proc.maxrss_kib >= 96 * 1024  # wait4's own figure of the reaped child
    assert processes.cpu_seconds(proc.pid) is None  # reaped: nothing left in /proc
    assert launcher.close() == []


def test_output_goes_to_files_and_describe_shows_it(tmp_path):
    launcher = rosutil.ProcessLauncher(tmp_path, env={**os.environ, 'GREETING': 'hi'})
    proc = launcher.start(sys.executable, '-c',
                          'import os, sys; print(os.environ["GREETING"]); print("oops", file=sys.stderr)',
                          name='echo')
    assert proc.wait(timeout=30) == 0
    assert proc.stdout() == 'hi\n' and proc.stderr() == 'oops\n'
    assert (tmp_path / 'echo.out').read_text() == 'hi\n'
    text = proc.describe()
    assert 'exit status 0' in text and 'hi' in text and 'oops' in text
    second = launcher.start(sys.executable, '-c', 'pass', name='echo')
    assert second.stdout_path.name == 'echo-1.out'
    launcher.close()


def test_wait_for_output_reports_an_early_exit(tmp_path):
    launcher = rosutil.ProcessLauncher(tmp_path)
    proc = launcher.start(sys.executable, '-c', 'print("bye")', name='quitter')
    with pytest.raises(AssertionError, match=r"quitter exited \(0\) without printing 'never'"):
        proc.wait_for_output('never', timeout=30)
    launcher.close()


def test_close_kills_descendants_that_left_the_group(tmp_path):
    # the child starts a grandchild in a new session (out of reach of killpg) and exits on SIGINT
    parent = textwrap.dedent(f"""
        import subprocess, sys, time
        subprocess.Popen([{sys.executable!r}, '-c', 'import time; time.sleep(120)'],
                         start_new_session=True)
        print('ready', flush=True)
        time.sleep(120)
    """)
    launcher = rosutil.ProcessLauncher(tmp_path)
    proc = launcher.start(sys.executable, '-c', parent, name='parent')
    proc.wait_for_output('ready', timeout=30)
    leftovers = launcher.close()
    assert len(leftovers) == 1 and 'time.sleep(120)' in leftovers[0]
    assert rosutil.find_processes_with_env(rosutil.PROCESS_TOKEN_VAR, launcher.token) == []


def test_close_kills_children_left_in_the_group(tmp_path):
    # the parent exits on SIGINT; its child (same group) ignores SIGINT and SIGTERM
    parent = textwrap.dedent(f"""
        import subprocess, sys, time
        child = subprocess.Popen([{sys.executable!r}, '-c', {_IGNORE!r}, 'SIGINT', 'SIGTERM'],
                                 stdout=subprocess.PIPE)
        child.stdout.readline()  # its handlers are in place
        print('ready', flush=True)
        time.sleep(120)
    """)
    launcher = rosutil.ProcessLauncher(tmp_path)
    proc = launcher.start(sys.executable, '-c', parent, name='parent')
    proc.wait_for_output('ready', timeout=30)
    leftovers = launcher.close()
    assert len(leftovers) == 1 and 'SIGINT SIGTERM' in leftovers[0]
    assert rosutil.find_processes_with_env(rosutil.PROCESS_TOKEN_VAR, launcher.token) == []


def test_processes_fixture_runs_console_scripts_on_the_test_domain(processes, ros_domain, request):
    assert 'multiprocess' in request.node.keywords
    proc = processes.start(sys.executable, '-c', 'import os; print(os.environ["ROS_DOMAIN_ID"])')
    assert proc.wait(timeout=30) == 0
    assert proc.stdout() == f'{ros_domain.domain_id}\n'


def test_unknown_console_script_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="'no_such_node' is not installed in"):
        rosutil.ProcessLauncher(tmp_path).start('no_such_node')


def test_run_script_check_reports_output():
    with pytest.raises(AssertionError, match=r'(?s)exited 2.*flm: error'):
        rosutil.run_script('flm', 'no-such-command', check=True)

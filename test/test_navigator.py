"""The navigator node: its files, start-up refusals, behaviour over real DDS, and a fuzz of its scan handler.

DDS tests run the installed executable (as ``ros2 run`` would) against an in-process rig node on this
test's own ROS_DOMAIN_ID, with an untrained exported policy of the real architecture.
"""

from __future__ import annotations

import ast
import json
import math
import subprocess
import sys
import time
import zipfile
from array import array
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import REPO, executable, wait_for
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

rclpy = pytest.importorskip("rclpy")

from geometry_msgs.msg import PoseStamped, Twist, TwistStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, qos_profile_sensor_data  # noqa: E402
from rclpy.time import Time  # noqa: E402
from sensor_msgs.msg import LaserScan  # noqa: E402
from std_msgs.msg import Empty, String  # noqa: E402

from iltd3_nav.export import export_random_policy  # noqa: E402
from iltd3_nav.nodes.common import StartupError  # noqa: E402
from iltd3_nav.nodes.navigator import PARAMETERS, NavigatorNode, history_time, main  # noqa: E402
from iltd3_nav.perception import abstract_scan, sector_centers  # noqa: E402

LIMITS = (0.0, 0.5, 1.0)  # v_min, v_max, w_max of export_random_policy's models
STALE_TIMEOUT = 0.5


@pytest.fixture(scope="module")
def model(tmp_path_factory) -> Path:
    return export_random_policy(tmp_path_factory.mktemp("model") / "random.pt")


def scan_message(beams: int = 360, distance: float = 3.0) -> LaserScan:
    msg = LaserScan()
    msg.header.frame_id = "laser"
    msg.angle_min, msg.angle_increment = -math.pi, 2 * math.pi / beams
    msg.range_min, msg.range_max = 0.1, 10.0
    msg.ranges = np.full(beams, distance, dtype=np.float32)
    return msg


def odom_message(x: float = 0.0, y: float = 0.0, yaw: float = 0.0) -> Odometry:
    msg = Odometry()
    msg.header.frame_id, msg.child_frame_id = "odom", "base_link"
    msg.pose.pose.position.x, msg.pose.pose.position.y = x, y
    msg.pose.pose.orientation.z, msg.pose.pose.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    return msg


def within_limits(v: float, w: float) -> bool:
    return math.isfinite(v) and math.isfinite(w) and LIMITS[0] <= v <= LIMITS[1] and abs(w) <= LIMITS[2]


# --- files: parameters, launch ------------------------------------------------------------------------

def test_params_file_documents_every_parameter_with_its_default():
    text = (REPO / "config" / "navigator.yaml").read_text()
    params = yaml.safe_load(text)["/**/navigator"]["ros__parameters"]
    declared = {p.name: p.default for p in PARAMETERS}
    unset = {name for name, default in declared.items() if isinstance(default, float) and math.isnan(default)}
    assert set(params) == set(declared) - unset
    assert all(params[name] == declared[name] for name in params)
    assert all(f"# {name}:" in text for name in unset)  # NaN defaults are documented, commented out


def test_help_lists_every_parameter(capsys):
    assert main(["navigator", "--help"]) == 0
    out = capsys.readouterr().out
    assert all(p.name in out for p in PARAMETERS)
    assert main(["navigator", "--bogus"]) == 2


def test_launch_file_builds_a_launch_description():
    path = REPO / "launch" / "navigator.launch.py"
    source = path.read_text()
    compile(source, str(path), "exec")
    try:
        import launch_ros  # noqa: F401  (only a real ROS 2 install has it)
        from launch import LaunchDescription
    except ImportError:
        tree = ast.parse(source)
        names = {node.name for node in tree.body if isinstance(node, ast.FunctionDef)}
        assert "generate_launch_description" in names
        assert "navigator.yaml" in source and (REPO / "config" / "navigator.yaml").exists()
        assert 'executable="navigator"' in source
        return
    namespace: dict = {}
    exec(compile(source, str(path), "exec"), namespace)
    assert isinstance(namespace["generate_launch_description"](), LaunchDescription)


# --- start-up refusals ----------------------------------------------------------------------------------

def mismatched_model(model: Path, out: Path) -> Path:
    """The same network with metadata claiming 40 sectors: the file loads, the network cannot take it."""
    import torch

    extra = {"metadata.json": ""}
    module = torch.jit.load(str(model), _extra_files=extra)
    metadata = json.loads(extra["metadata.json"])
    metadata["observation"]["sectors"] = 40
    torch.jit.save(module, str(out), _extra_files={"metadata.json": json.dumps(metadata)})
    return out


def nan_model(model: Path, out: Path) -> Path:
    """The same file with NaN weights, as a diverged training would leave them (``iltd3 export`` refuses that,
    so the module is edited directly; written without the numpy step, it is fused at load)."""
    import torch

    extra = {"metadata.json": ""}
    module = torch.jit.load(str(model), _extra_files=extra)
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.fill_(float("nan"))
    torch.jit.save(module, str(out), _extra_files=extra)
    return out


def test_bad_model_refuses_to_start_with_one_clear_line(launch, model, tmp_path):
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a model at all")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(model.read_bytes()[: model.stat().st_size // 2])
    cases = {
        tmp_path / "missing.pt": "no such model file",
        garbage: "not an exported model",
        truncated: "not an exported model",
        mismatched_model(model, tmp_path / "mismatched.pt"): "built for 38 inputs, the observation it describes has 42",
        nan_model(model, tmp_path / "nan.pt"): "model returns non-finite commands",
    }
    assert not zipfile.is_zipfile(truncated)
    procs = {path: launch([*executable("navigator"), "--ros-args", "-p", f"model_path:={path}"])
             for path in cases}
    for path, reason in cases.items():
        out, _ = procs[path].communicate(timeout=60)
        lines = out.strip().splitlines()
        assert procs[path].returncode == 1, out
        assert len(lines) == 1, out
        assert str(path) in lines[0] and reason in lines[0] and "Traceback" not in out


def test_a_parameter_of_the_wrong_type_or_a_bad_topic_name_refuses_to_start_with_one_line(launch, model):
    """A string or a bool for a float parameter, or a topic name rcl refuses, is refused before anything runs,
    as one line, status 1 (an integer for a float is fine: test_integers_pass_for_float_parameters)."""
    cases = {"goal_x:=abc": "parameter goal_x='abc' must be a float",
             "stale_timeout:=true": "parameter stale_timeout=True must be a float",
             "cmd_vel_topic:=cmd vel": "parameter cmd_vel_topic='cmd vel' is not a topic name: topic name must not "
                                       "contain characters other than alphanumerics"}
    procs = {param: launch([*executable("navigator"), "--ros-args", "-p", f"model_path:={model}", "-p", param])
             for param in cases}
    for param, reason in cases.items():
        out, _ = procs[param].communicate(timeout=60)
        lines = out.strip().splitlines()
        assert procs[param].returncode == 1, out
        assert len(lines) == 1 and "Traceback" not in out, out
        assert lines[0].startswith("[FATAL]") and f"[navigator]: cannot start: {reason}" in lines[0], out


# --- over real DDS --------------------------------------------------------------------------------------

class Rig:
    """Plays lidar and odometry to the navigator and records what it sends."""

    def __init__(self, stamped: bool = False) -> None:
        rclpy.init()
        self.node = rclpy.create_node("navigator_test_rig")
        self.scan_pub = self.node.create_publisher(LaserScan, "/scan", qos_profile_sensor_data)
        self.odom_pub = self.node.create_publisher(Odometry, "/odom", 10)
        self.goal_pub = self.node.create_publisher(PoseStamped, "/goal_pose", 10)
        self.cancel_pub = self.node.create_publisher(Empty, "/navigator/cancel", 10)
        self.commands: list[tuple[float, float, float]] = []  # (receive time, v, w)
        self.status: list[dict] = []
        cmd_type = TwistStamped if stamped else Twist
        self.node.create_subscription(cmd_type, "/cmd_vel", self._on_cmd, 10)
        latched = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(String, "/navigator/status", self._on_status, latched)
        self.sectors: list[LaserScan] = []
        self.node.create_subscription(LaserScan, "/navigator/sectors", self.sectors.append, 10)  # as RViz does
        self.scan = scan_message()
        self.playing, self.last_scan = True, -math.inf

    def _on_cmd(self, msg) -> None:
        twist = msg.twist if isinstance(msg, TwistStamped) else msg
        self.commands.append((time.monotonic(), twist.linear.x, twist.angular.z))

    def _on_status(self, msg: String) -> None:
        self.status.append(json.loads(msg.data))

    def pump(self) -> None:
        """Publish odometry + scan at 20 Hz while playing; spin either way."""
        if self.playing and time.monotonic() - self.last_scan >= 0.05:
            self.odom_pub.publish(odom_message())
            self.scan_pub.publish(self.scan)
            self.last_scan = time.monotonic()
        rclpy.spin_once(self.node, timeout_sec=0.01)

    def connected(self, timeout: float = 20.0) -> None:
        """Wait for discovery both ways (start-up loads torch; discovery can take seconds)."""
        pubs = (self.scan_pub, self.odom_pub, self.goal_pub, self.cancel_pub)
        assert wait_for(lambda: all(p.get_subscription_count() for p in pubs)
                        and self.node.count_publishers("/cmd_vel") and self.status, timeout, self.pump)

    def state(self) -> str | None:
        return self.status[-1]["state"] if self.status else None

    def until(self, predicate, timeout: float = 10.0) -> bool:
        return wait_for(predicate, timeout, self.pump)

    def send_goal(self, x: float, y: float, frame: str = "odom") -> None:
        msg = PoseStamped()
        msg.header.frame_id = frame
        msg.pose.position.x, msg.pose.position.y = x, y
        msg.pose.orientation.w = 1.0
        self.goal_pub.publish(msg)

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown()


@pytest.fixture
def rig(ros_env):
    rig = Rig()
    yield rig
    rig.close()


def start_navigator(launch, model: Path, *params: str, params_file: Path | None = None,
                    prefix: tuple[str, ...] = (), remaps: tuple[str, ...] = (), **launch_kwargs) -> subprocess.Popen:
    args = [*prefix, *executable("navigator"), "--ros-args"]
    for remap in remaps:
        args += ["-r", remap]
    if params_file is not None:
        args += ["--params-file", str(params_file)]
    args += ["-p", f"model_path:={model}", "-p", f"stale_timeout:={STALE_TIMEOUT}"]
    for param in params:
        args += ["-p", param]
    return launch(args, **launch_kwargs)


def output_of(proc: subprocess.Popen) -> str:
    proc.send_signal(2)
    return proc.communicate(timeout=10)[0]


def test_scans_in_commands_out_then_stale_input_stops_and_recovers(launch, rig, model):
    proc = start_navigator(launch, model, "goal_x:=3.0", "goal_y:=0.0")
    rig.connected()
    assert rig.until(lambda: len(rig.commands) >= 20 and rig.state() == "navigating"), rig.status
    assert all(within_limits(v, w) for _, v, w in rig.commands)
    assert rig.status[-1]["distance"] == pytest.approx(3.0, abs=0.01)
    assert rig.until(lambda: rig.sectors), "what the policy saw, over DDS to a reliable subscriber"
    assert rig.sectors[-1].header.frame_id == "base_link" and list(rig.sectors[-1].ranges) == [3.0] * 36

    rig.playing = False  # the lidar and odometry go silent
    stopped_at = rig.last_scan
    assert rig.until(lambda: rig.state() == "stale-input", timeout=5.0), rig.status
    zeros = [t for t, v, w in rig.commands if t > stopped_at and v == 0.0 and w == 0.0]
    assert zeros and zeros[0] - stopped_at < STALE_TIMEOUT + 0.3  # watchdog tick + DDS + a loaded machine
    assert all(v == 0.0 and w == 0.0 for t, v, w in rig.commands if t > zeros[0])

    rig.playing = True
    assert rig.until(lambda: rig.state() == "navigating", timeout=5.0), rig.status
    proc.send_signal(2)  # keep playing while it shuts down: the last word must still be a stop
    assert rig.until(lambda: proc.poll() is not None)
    rig.playing = False
    assert rig.until(lambda: rig.commands[-1][1:] == (0.0, 0.0), timeout=2.0)
    out = proc.communicate(timeout=10)[0]
    # logged once per state change, not per tick (before the first scan, discovery may match odometry first and
    # log "no scan" while waiting: that is not the silence this test made)
    silence = out[out.index("navigating: navigating"):]
    assert silence.count("stale-input: no") == 1, out


# The executable run as on a robot without torch: any import of it fails.
WITHOUT_TORCH = (sys.executable, "-c", """
import importlib.abc, runpy, sys
class NoTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name == "torch" or name.startswith("torch."):
            raise ModuleNotFoundError(f"No module named {name!r}")
sys.meta_path.insert(0, NoTorch())
sys.argv = sys.argv[1:]
runpy.run_path(sys.argv[0], run_name="__main__")
""")


def test_the_navigator_drives_without_torch(launch, rig, model):
    """The exported file carries its numpy decision step: a robot needs no torch to run the navigator."""
    proc = start_navigator(launch, model, "goal_x:=3.0", "goal_y:=0.0", prefix=WITHOUT_TORCH)
    rig.connected()
    assert rig.until(lambda: len(rig.commands) >= 10 and rig.state() == "navigating"), (rig.status, proc.poll())
    assert all(within_limits(v, w) for _, v, w in rig.commands)


# What a job started with `cmd &` from a script (or a non-interactive shell) starts as: SIGINT ignored.
SIGINT_IGNORED = ("sh", "-c", "trap '' INT; exec \"$@\"", "sh")


def test_sigint_stops_a_navigator_that_inherited_sigint_ignored(launch, rig, model):
    """bench/navigator_latency.py run as a background job: its navigator spun on after the SIGINT and was
    killed 10 s later (the scans before it did not matter; how it was started did). Python installs its
    KeyboardInterrupt handler only when SIGINT starts at SIG_DFL; rclpy's own handlers (off in run_node) take
    SIGINT whatever it inherited, and so must run_node's. Exits measured here: 0.7-1.3 s on a loaded machine."""
    ignored = subprocess.run([*SIGINT_IGNORED, "grep", "^SigIgn:", "/proc/self/status"],
                             capture_output=True, text=True, check=True).stdout
    assert int(ignored.split()[1], 16) & 1 << (2 - 1), ignored  # the prefix really starts it with SIGINT ignored
    proc = start_navigator(launch, model, "goal_x:=100.0", "goal_y:=0.0", prefix=SIGINT_IGNORED)
    rig.connected()
    period, next_scan = 1 / 40, time.monotonic()
    for _ in range(200):  # 5 s of lidar + odometry at 40 Hz, as the bench streams it
        rig.odom_pub.publish(odom_message())
        rig.scan_pub.publish(rig.scan)
        next_scan += period
        while (left := next_scan - time.monotonic()) > 0:
            rclpy.spin_once(rig.node, timeout_sec=left)
    assert len(rig.commands) >= 150 and rig.state() == "navigating", (len(rig.commands), rig.status)
    assert any(v > 0.0 for _, v, _ in rig.commands)
    proc.send_signal(2)  # the rig keeps playing at 20 Hz: the last word must still be the stop
    sent = time.monotonic()
    assert rig.until(lambda: proc.poll() is not None, timeout=3.0), "navigator ignored SIGINT"
    exited = time.monotonic() - sent
    rig.playing = False
    assert rig.until(lambda: rig.commands[-1][1:] == (0.0, 0.0), timeout=2.0), rig.commands[-3:]
    assert proc.returncode == 0 and exited < 3.0, (proc.returncode, exited, proc.communicate()[0][-2000:])


@pytest.mark.parametrize("bad", [
    dict(ranges=np.full(360, np.nan, dtype=np.float32)),
    dict(ranges=np.zeros(0, dtype=np.float32)),
    dict(angle_increment=0.0),
    dict(range_min=5.0, range_max=1.0),
], ids=["all-nan", "empty", "zero-increment", "inverted-limits"])
def test_bad_scan_yields_zero_velocity_not_a_crash(launch, rig, model, bad):
    proc = start_navigator(launch, model, "goal_x:=3.0", "goal_y:=0.0")
    rig.connected()
    assert rig.until(lambda: rig.state() == "navigating"), rig.status
    good = rig.scan
    rig.scan = scan_message()
    for field, value in bad.items():
        setattr(rig.scan, field, value)
    switched = time.monotonic()
    assert rig.until(lambda: rig.state() == "error"), rig.status
    assert rig.until(lambda: sum(t > switched + 0.2 for t, _, _ in rig.commands) >= 3)
    assert all(v == 0.0 and w == 0.0 for t, v, w in rig.commands if t > switched + 0.2)
    assert proc.poll() is None
    rig.scan = good
    assert rig.until(lambda: rig.state() == "navigating"), rig.status


def test_goals_from_topic_frames_refused_and_cancel(launch, ros_env, model):
    rig = Rig(stamped=True)
    try:
        proc = start_navigator(launch, model, "cmd_vel_stamped:=true",
                               params_file=REPO / "config" / "navigator.yaml")
        rig.connected()
        assert rig.state() == "idle" and not rig.commands  # no goal: the robot is left alone

        rig.send_goal(2.0, 1.0, frame="map")
        heard = len(rig.status)
        assert rig.until(lambda: len(rig.status) >= heard + 2)  # two status heartbeats later ...
        assert rig.state() == "idle" and not rig.commands  # ... the refused goal moved nothing

        rig.send_goal(2.0, 1.0)
        assert rig.until(lambda: rig.state() == "navigating" and len(rig.commands) >= 5), rig.status
        assert rig.status[-1]["distance"] == pytest.approx(math.hypot(2.0, 1.0), abs=0.01)
        assert all(within_limits(v, w) for _, v, w in rig.commands)

        rig.cancel_pub.publish(Empty())
        assert rig.until(lambda: rig.state() == "idle"), rig.status
        assert rig.until(lambda: rig.commands[-1][1:] == (0.0, 0.0))
        count = len(rig.commands)
        rig.until(lambda: False, timeout=0.5)
        assert len(rig.commands) == count  # one stop, then silence while idle

        rig.send_goal(-1.0, 0.0)
        assert rig.until(lambda: rig.state() == "navigating"), rig.status
        rig.send_goal(0.0, 0.0, frame="")  # an empty frame cancels too
        assert rig.until(lambda: rig.state() == "idle"), rig.status
        out = output_of(proc)
    finally:
        rig.close()
    assert "goal refused: frame 'map' is not the odometry frame 'odom'" in out
    assert out.count("goal cancelled") == 2


def test_a_namespace_moves_the_topics_and_keeps_the_params_file(launch, ros_env, model, tmp_path):
    # as `ros2 launch iltd3_nav navigator.launch.py namespace:=robot1` starts it
    log = tmp_path / "navigator.log"
    start_navigator(launch, model, params_file=REPO / "config" / "navigator.yaml", remaps=("__ns:=/robot1",),
                    stdout=log.open("w"))
    assert wait_for(lambda: "deciding per" in log.read_text(), 30.0), log.read_text()
    text = log.read_text()
    assert "/robot1/scan + /robot1/odom -> /robot1/cmd_vel (Twist)" in text, text
    assert "[WARN]" not in text  # the shipped file's section matches the node in a namespace too


def test_goal_reached_stops_and_reports(launch, rig, model):
    # Drive towards a far goal first: commands arriving prove the cmd_vel link is up, so the single stop sent
    # on arrival cannot be lost to discovery (a goal reached at the first scan was, once in CI).
    start_navigator(launch, model, "goal_x:=5.0", "goal_y:=0.0")
    rig.connected()
    assert rig.until(lambda: rig.state() == "navigating" and rig.commands), rig.status
    rig.send_goal(0.1, 0.0)  # the rig's robot sits at the origin
    assert rig.until(lambda: rig.state() == "reached" and rig.commands[-1][1:] == (0.0, 0.0)), rig.status
    count = len(rig.commands)
    rig.until(lambda: False, timeout=0.5)
    assert len(rig.commands) == count  # one stop, then silence


class Recorder:
    """Stands in for the cmd_vel publisher."""

    def __init__(self) -> None:
        self.sent: list[Twist] = []

    def publish(self, msg: Twist) -> None:
        self.sent.append(msg)


@pytest.fixture
def one_torch_thread():
    """As in the navigator's main(): with two threads on a busy machine each tiny op waits on a descheduled
    thread (measured here: 45 ms instead of 0.4 ms per decision)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def in_process_navigator(model: Path, **params) -> tuple[NavigatorNode, Recorder]:
    """A navigator in this process whose commands land in a Recorder (call after rclpy.init())."""
    node = NavigatorNode(parameter_overrides=[Parameter(k, value=v) for k, v in
                                              {"model_path": str(model), **params}.items()])
    node.cmd_pub = recorder = Recorder()
    return node, recorder


def test_period_mode_decides_at_the_model_control_period(ros_env, model, one_torch_thread):
    rclpy.init()
    node, recorder = in_process_navigator(model, goal_x=50.0, goal_y=0.0, control_mode="period")
    scan, odom = scan_message(), odom_message()
    try:
        start = time.monotonic()
        while time.monotonic() - start < 2.0:  # scans at up to 100 Hz for 2 s
            node.on_odom(odom)
            node.on_scan(scan)
            rclpy.spin_once(node, timeout_sec=0.01)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    assert 8 <= len(recorder.sent) <= 26  # ~20 decisions at the model's 0.1 s, not one per scan
    assert all(within_limits(m.linear.x, m.angular.z) for m in recorder.sent)


def test_the_policy_gets_the_lidar_offset_as_the_e_stop_does(ros_env, model, one_torch_thread):
    rclpy.init()
    node, recorder = in_process_navigator(model, goal_x=50.0, goal_y=0.0, lidar_x_offset=0.2)
    offsets, act = [], node.policy.act
    node.policy.act = lambda *args, **kwargs: offsets.append(kwargs["lidar_x_offset"]) or act(*args, **kwargs)
    try:
        node.on_odom(odom_message())
        node.on_scan(scan_message())
    finally:
        node.destroy_node()
        rclpy.shutdown()
    assert offsets == [0.2] and len(recorder.sent) == 1


def test_the_policy_is_told_when_the_e_stop_held_its_last_command(ros_env, model, one_torch_thread):
    """So its rotate recovery counts a robot held in front of an obstacle as standing and turns it away."""
    rclpy.init()
    node, recorder = in_process_navigator(model, goal_x=50.0, goal_y=0.0)
    held = []
    node.policy.act = lambda *args, **kwargs: held.append(kwargs["held"]) or (0.4, 0.0)  # full ahead
    blocked, open_ = scan_message(distance=0.25), scan_message(distance=3.0)  # 0.25 m: inside the stop distance
    unusable = scan_message(distance=math.nan)  # a fault: the policy is not asked, and held stays as it was
    try:
        for scan in (blocked, blocked, unusable, blocked, open_, open_, blocked):
            node.on_odom(odom_message())
            node.on_scan(scan)
        node.start_goal(40.0, 0.0, "odom")
        node.on_odom(odom_message())
        node.on_scan(open_)
    finally:
        node.destroy_node()
        rclpy.shutdown()
    assert held == [False, True, True, True, False, False, False], "the last decision's; a new goal forgets it"
    assert [m.linear.x for m in recorder.sent] == [0.0, 0.0, 0.0, 0.0, 0.4, 0.4, 0.0, 0.4]


# --- the node's handlers called in-process (no DDS) ------------------------------------------------------

def test_history_time_is_the_scan_stamp_unless_unset_or_far_off():
    assert history_time(100.02, 100.05, 0.5) == (100.02, None)
    assert history_time(100.3, 100.05, 0.5) == (100.3, None)  # a lidar clock a little ahead is fine
    assert history_time(0.0, 100.05, 0.5) == (100.05, "unset")
    assert history_time(99.0, 100.05, 0.5) == (100.05, "far")
    assert history_time(100.6, 100.05, 0.5) == (100.05, "far")


@pytest.fixture
def navigator(ros_env, model, one_torch_thread):
    """``navigator(**params)``: in-process navigators with their Recorders; destroyed and rclpy shut down after."""
    rclpy.init()
    nodes = []

    def make(**params):
        nodes.append(in_process_navigator(model, **params))
        return nodes[-1]

    yield make
    for node, _ in nodes:
        node.destroy_node()
    rclpy.shutdown()


class Warnings:
    """Stands in for the node's logger, keeping its warnings."""

    def __init__(self, logger) -> None:
        self.logger, self.lines = logger, []

    def warning(self, text: str) -> None:
        self.lines.append(text)

    def __getattr__(self, name):
        return getattr(self.logger, name)


def spy_on_stamps(node: NavigatorNode) -> list[float]:
    stamps: list[float] = []
    act = node.policy.act
    node.policy.act = lambda *args, stamp, **kwargs: stamps.append(stamp) or act(*args, stamp=stamp, **kwargs)
    return stamps


@pytest.mark.parametrize("mode", ["scan", "period"])
def test_policy_history_is_sampled_on_the_scan_stamp(navigator, mode):
    node, recorder = navigator(goal_x=50.0, goal_y=0.0, control_mode=mode)
    stamps = spy_on_stamps(node)
    logger = Warnings(node.get_logger())
    node.get_logger = lambda: logger
    scan, odom = scan_message(), odom_message()

    def play(stamp: float | None) -> float:
        """One odometry + scan stamped ``stamp`` s from now (None: unset); the decision's history time."""
        before = node.now()
        scan.header.stamp = Time(seconds=0).to_msg() if stamp is None else Time(seconds=before + stamp).to_msg()
        node.on_odom(odom)
        node.on_scan(scan)
        if mode == "period":
            node.on_control_timer()
        assert node.supervisor.status()["state"] == "navigating"
        return stamps[-1] - before

    assert play(-0.08) == pytest.approx(-0.08, abs=1e-6)  # the sensor's time, not the receive time
    assert play(0.3) == pytest.approx(0.3, abs=1e-6)
    for off in (-30.0, -30.0, 30.0):  # more than stale_timeout off the node clock: the receive time
        assert 0.0 <= play(off) < 0.5
    assert play(None) >= 0.0  # unset: the receive time
    assert play(-0.05) == pytest.approx(-0.05, abs=1e-6)  # good stamps are used again
    assert [line.split(":")[0] for line in logger.lines] == [  # each kind of fallback logged once
        "scan header.stamp is -30.000 s off the node clock (more than stale_timeout=0.5 s)",
        "scans carry no header.stamp"]
    assert recorder.sent


def goal_message(x: float, y: float, frame: str = "odom") -> PoseStamped:
    msg = PoseStamped()
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y = x, y
    return msg


class CountingPolicy:
    """The node's policy, counting the node's reset() calls (the runtime's own resets stay inside it)."""

    def __init__(self, policy) -> None:
        self.policy, self.resets = policy, 0

    def reset(self) -> None:
        self.resets += 1
        self.policy.reset()

    def __getattr__(self, name):
        return getattr(self.policy, name)


def test_a_repeated_goal_keeps_the_episode_and_a_different_one_restarts(navigator):
    node, recorder = navigator(trust_goal_frame=True)
    node.policy = policy = CountingPolicy(node.policy)
    node.on_goal(goal_message(2.0, 1.0))
    for _ in range(3):
        node.on_odom(odom_message())
        node.on_scan(scan_message())
        node.on_goal(goal_message(2.0, 1.0))  # a goal publisher repeating itself; an RViz double click
        node.on_goal(goal_message(2.01, 1.0))
    assert policy.resets == 1 and node.supervisor.goal == (2.0, 1.0)
    assert node.supervisor.status()["state"] == "navigating" and len(recorder.sent) == 3
    node.on_goal(goal_message(2.5, 1.0))
    assert policy.resets == 2 and node.supervisor.goal == (2.5, 1.0)
    node.on_goal(goal_message(2.5, 1.0, frame="map"))  # another frame is another goal
    assert policy.resets == 3


def test_inputs_are_ignored_while_the_sim_clock_reads_zero(navigator):
    """use_sim_time without /clock: every input would arrive at t = 0 and look fresh forever (the watchdog
    timer does not run either), so a lidar that died would leave the last command standing."""
    node, recorder = navigator(goal_x=50.0, goal_y=0.0, use_sim_time=True)
    for _ in range(3):
        node.on_odom(odom_message())
        node.on_scan(scan_message())
    assert recorder.sent == [] and node.supervisor.distance is None
    node.get_clock().set_ros_time_override(Time(seconds=5.0))  # what the first /clock message does
    node.on_odom(odom_message())
    node.on_scan(scan_message())
    assert len(recorder.sent) == 1 and node.supervisor.status()["state"] == "navigating"


@pytest.mark.parametrize("name", ["lidar_x_offset", "lidar_yaw_offset"])
def test_non_finite_lidar_offsets_refuse_to_start(ros_env, model, name):
    rclpy.init()
    try:
        with pytest.raises(StartupError, match=f"{name}=nan must be a finite number"):
            in_process_navigator(model, **{name: math.nan})
    finally:
        rclpy.shutdown()


def test_a_goal_parameter_without_its_other_half_or_infinite_refuses_to_start(ros_env, model):
    rclpy.init()
    try:
        for goal, shown in (({"goal_x": 1.0}, r"goal_x=1\.0, goal_y=nan"),
                            ({"goal_x": math.inf, "goal_y": math.inf}, "goal_x=inf, goal_y=inf")):  # not "unset"
            with pytest.raises(StartupError, match=f"{shown}: set both .finite. or neither"):
                in_process_navigator(model, **goal)
    finally:
        rclpy.shutdown()


def test_the_speed_cap_and_the_stop_distance_parameters_apply(ros_env, model, one_torch_thread):
    """The robot's own limits (max_linear_velocity, stop_distance) narrow what the policy asks for."""
    rclpy.init()
    try:
        capped, capped_sent = in_process_navigator(model, goal_x=50.0, goal_y=0.0, max_linear_velocity=0.1)
        wary, wary_sent = in_process_navigator(model, goal_x=50.0, goal_y=0.0, stop_distance=1.0)
        for node, distance in ((capped, 3.0), (wary, 0.6)):  # 0.6 m ahead: inside the 1.0 m asked for
            node.policy.act = lambda *args, **kwargs: (0.4, 0.0)  # full ahead
            node.on_odom(odom_message())
            node.on_scan(scan_message(distance=distance))
            node.destroy_node()
    finally:
        rclpy.shutdown()
    assert capped_sent.sent[-1].linear.x == pytest.approx(0.1)
    assert wary_sent.sent[-1].linear.x == 0.0 and wary.supervisor.status()["state"] == "blocked"


def test_a_non_finite_goal_is_refused_and_a_cancel_stops_at_once(ros_env, model, one_torch_thread):
    rclpy.init()
    node, recorder = in_process_navigator(model, goal_x=50.0, goal_y=0.0)
    try:
        node.policy.act = lambda *args, **kwargs: (0.4, 0.0)
        node.on_odom(odom_message())
        node.on_scan(scan_message())
        goal = PoseStamped()
        goal.header.frame_id = "odom"
        goal.pose.position.x = math.nan
        node.on_goal(goal)  # refused with a log line; the goal being pursued stays
        assert node.supervisor.goal == (50.0, 0.0) and recorder.sent[-1].linear.x == 0.4
        node.on_cancel(Empty())
        assert recorder.sent[-1].linear.x == 0.0 and node.supervisor.goal is None  # now, not at the next tick
    finally:
        node.destroy_node()
        rclpy.shutdown()


def set_clock(node: NavigatorNode, nanoseconds: int) -> None:
    """What a /clock message does to a use_sim_time node; integer nanoseconds keep the ages exact."""
    node.get_clock().set_ros_time_override(Time(nanoseconds=nanoseconds))


T0 = 10_000_000_000  # ns on the sim clock
TIMEOUT_NS = int(STALE_TIMEOUT * 1e9)


def full_ahead(*args, **kwargs) -> tuple[float, float]:
    return 0.4, 0.0


def test_an_input_exactly_stale_timeout_old_is_fresh_and_one_nanosecond_more_is_stale(navigator):
    """"Older than stale_timeout" stops the robot: an age equal to it still passes (safety: age > timeout), for
    the scan (judged by the watchdog) and the odometry (judged on the next scan) alike."""
    node, recorder = navigator(goal_x=50.0, goal_y=0.0, use_sim_time=True, stale_timeout=STALE_TIMEOUT)
    node.policy.act = full_ahead
    set_clock(node, T0)
    node.on_odom(odom_message())
    node.on_scan(scan_message())
    assert node.supervisor.status()["state"] == "navigating" and recorder.sent[-1].linear.x == 0.4

    set_clock(node, T0 + TIMEOUT_NS)  # the scan exactly stale_timeout old, the odometry fresh
    node.on_odom(odom_message())
    node.on_watchdog()
    assert node.supervisor.status()["state"] == "navigating" and len(recorder.sent) == 1  # no stop sent
    set_clock(node, T0 + TIMEOUT_NS + 1)
    node.on_watchdog()
    assert node.supervisor.status()["detail"] == "no scan for more than 0.5 s" and recorder.sent[-1].linear.x == 0.0

    t1 = T0 + 2 * TIMEOUT_NS  # odometry, then scans until it is exactly stale_timeout old, then 1 ns older
    set_clock(node, t1)
    node.on_odom(odom_message())
    for now in (t1, t1 + TIMEOUT_NS):
        set_clock(node, now)
        node.on_scan(scan_message())
        assert node.supervisor.status()["state"] == "navigating" and recorder.sent[-1].linear.x == 0.4
    set_clock(node, t1 + TIMEOUT_NS + 1)
    node.on_scan(scan_message())
    assert node.supervisor.status()["detail"] == "no odometry for more than 0.5 s"
    assert recorder.sent[-1].linear.x == 0.0


def test_period_mode_stops_on_a_scan_stale_by_its_receive_time(navigator):
    """In period mode each tick decides on the latest scan, however old: its age counts from when it arrived,
    not from the tick that reuses it, so a lidar that went silent stops the robot there too."""
    node, recorder = navigator(goal_x=50.0, goal_y=0.0, control_mode="period", use_sim_time=True,
                               stale_timeout=STALE_TIMEOUT)
    node.policy.act = full_ahead
    tenth = TIMEOUT_NS // 5  # 0.1 s
    set_clock(node, T0)
    node.on_odom(odom_message())
    node.on_scan(scan_message())
    assert recorder.sent == []  # period mode: scans do not decide, ticks do
    for tick in (1, 2, 3):
        set_clock(node, T0 + tick * tenth)
        node.on_odom(odom_message())  # odometry stays fresh; the lidar is silent after T0
        node.on_control_timer()
        assert node.supervisor.status()["state"] == "navigating" and recorder.sent[-1].linear.x == 0.4
    set_clock(node, T0 + 6 * tenth)  # the scan is 0.6 s old, the odometry 0.3 s
    node.on_control_timer()
    assert node.supervisor.status()["detail"] == "no scan for more than 0.5 s"
    assert recorder.sent[-1].linear.x == 0.0 and recorder.sent[-1].angular.z == 0.0
    set_clock(node, T0 + 7 * tenth)
    node.on_control_timer()  # ticks go on sending stops while the scan stays stale
    assert recorder.sent[-1].linear.x == 0.0 and len(recorder.sent) == 5
    node.on_odom(odom_message())
    node.on_scan(scan_message())  # the lidar is back
    set_clock(node, T0 + 8 * tenth)
    node.on_control_timer()
    assert node.supervisor.status()["state"] == "navigating" and recorder.sent[-1].linear.x == 0.4


def test_best_effort_odometry_reaches_the_navigator(navigator):
    """Odometry published with the sensor-data profile (best effort, as many drivers do) is received: a reliable
    subscription would never match such a publisher. Over DDS, within this process."""
    node, _ = navigator(goal_x=3.0, goal_y=0.0)
    driver = rclpy.create_node("best_effort_odometry")
    try:
        odom_pub = driver.create_publisher(Odometry, "/odom", qos_profile_sensor_data)

        def publish_and_spin() -> None:
            odom_pub.publish(odom_message(x=1.0))
            rclpy.spin_once(node, timeout_sec=0.05)

        assert wait_for(lambda: node.supervisor.distance is not None, 10.0, publish_and_spin)
    finally:
        driver.destroy_node()
    assert node.supervisor.distance == pytest.approx(2.0)


@pytest.mark.parametrize("frame", [None, "base_footprint"], ids=["default-frame", "cmd_vel_frame_id"])
def test_stamped_commands_carry_the_command_frame_and_the_node_clock(navigator, frame):
    """cmd_vel_stamped: header.frame_id is cmd_vel_frame_id (base_link by default), header.stamp the node clock's
    time of sending (ROS time under use_sim_time)."""
    params = {} if frame is None else {"cmd_vel_frame_id": frame}
    node, recorder = navigator(goal_x=50.0, goal_y=0.0, cmd_vel_stamped=True, use_sim_time=True, **params)
    node.policy.act = lambda *args, **kwargs: (0.4, 0.2)
    set_clock(node, 12_250_000_000)
    node.on_odom(odom_message())
    node.on_scan(scan_message())
    set_clock(node, 13_000_000_007)
    node.on_cancel(Empty())  # the stop goes out at once
    assert all(isinstance(m, TwistStamped) for m in recorder.sent) and len(recorder.sent) == 2
    assert [m.header.frame_id for m in recorder.sent] == [frame or "base_link"] * 2
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in recorder.sent] == [(12, 250_000_000), (13, 7)]
    assert [(m.twist.linear.x, m.twist.angular.z) for m in recorder.sent] == [(0.4, 0.2), (0.0, 0.0)]


def test_status_goes_out_once_per_state_change_not_once_per_scan(navigator):
    """Besides the 2 Hz heartbeat (a timer, not run here), one status message on each state change, carrying
    the new state."""
    node, _ = navigator(goal_x=50.0, goal_y=0.0)
    node.status_pub = statuses = Recorder()
    node.policy.act = full_ahead
    blocked, open_ = scan_message(distance=0.25), scan_message()  # 0.25 m: inside the stop distance
    for scan in [open_] * 5 + [blocked] * 5 + [open_] * 5:
        node.on_odom(odom_message())
        node.on_scan(scan)
    node.on_cancel(Empty())
    node.on_watchdog()  # idle: nothing new
    assert [json.loads(m.data)["state"] for m in statuses.sent] == ["navigating", "blocked", "navigating", "idle"]


def test_integers_pass_for_float_parameters(ros_env, model, one_torch_thread):
    """goal_x:=2 on the command line is an integer parameter; the node takes it as 2.0."""
    rclpy.init()
    try:
        node = NavigatorNode(cli_args=["--ros-args", "-p", "goal_x:=2", "-p", "goal_y:=-1", "-p", "stale_timeout:=1"],
                             parameter_overrides=[Parameter("model_path", value=str(model))])
        try:
            assert node.get_parameter("goal_x").type_ == Parameter.Type.INTEGER  # as given
            assert node.supervisor.goal == (2.0, -1.0) and all(type(c) is float for c in node.supervisor.goal)
            assert node.supervisor.config.stale_timeout == 1.0
        finally:
            node.destroy_node()
    finally:
        rclpy.shutdown()


def test_sectors_show_what_the_policy_saw_while_someone_subscribes(navigator):
    """~/sectors: one beam per sector at its centre bearing, the sector minima of the scan the policy decided on
    (seen from the base centre, capped at the model's max range), in the base frame, stamped as the scan; nothing
    without a subscriber, nor for a scan the policy never saw."""
    node, _ = navigator(goal_x=50.0, goal_y=0.0, lidar_x_offset=0.1, cmd_vel_frame_id="base_footprint")
    scan = scan_message(beams=720, distance=8.0)  # beyond the model's 5 m: capped
    bearings = -math.pi + np.arange(720) * scan.angle_increment
    np.asarray(scan.ranges)[np.abs(bearings - math.pi / 2) < 0.02] = 1.0  # a post 1 m to the lidar's left
    scan.header.stamp.sec, scan.header.stamp.nanosec = 1234, 5678
    node.sectors_pub = sent = Recorder()
    node.sectors_pub.get_subscription_count = lambda: 0
    node.on_odom(odom_message())
    node.on_scan(scan)
    assert sent.sent == [], "not built while nobody subscribes"
    node.sectors_pub.get_subscription_count = lambda: 1
    node.on_scan(scan)
    node.on_scan(scan_message(distance=math.nan))  # refused: the policy is not asked, no sectors
    (msg,) = sent.sent
    assert msg.header.frame_id == "base_footprint" and (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1234, 5678)
    assert len(msg.ranges) == 36 and msg.range_max == 5.0
    np.testing.assert_allclose(msg.angle_min + np.arange(36) * msg.angle_increment, sector_centers(36), atol=1e-12)
    expected = abstract_scan(np.asarray(scan.ranges), scan.angle_min, scan.angle_increment, scan.range_min,
                             scan.range_max, max_range=5.0, lidar_x_offset=0.1)
    np.testing.assert_allclose(msg.ranges, expected, rtol=1e-6)
    post = int(np.argmin(expected))
    assert abs(sector_centers(36)[post] - math.pi / 2) < math.radians(10) and 0.9 < expected[post] < 1.1
    assert np.sum(expected == 5.0) >= 34, "the post's sector (and a neighbour it reaches into), the rest capped"


# --- fuzz: the scan handler in-process ------------------------------------------------------------------

EXAMPLES, SCANS_PER_EXAMPLE = 1_000, 10  # 10,000 scans; each example is one lidar with its own geometry
SPECIAL = np.array([np.nan, np.inf, -np.inf, 0.0, -1.0, 3e38, 1e-30], dtype=np.float32)
float32s = st.floats(width=32, allow_nan=True, allow_infinity=True)


def mostly(sane: st.SearchStrategy, odd: st.SearchStrategy) -> st.SearchStrategy:
    """Sane values three times in four, so the policy path gets as much fuzzing as the refusals."""
    return st.sampled_from([sane, sane, sane, odd]).flatmap(lambda strategy: strategy)  # one_of dedupes


@st.composite
def lidar_runs(draw) -> list[LaserScan]:
    """Scans from one random lidar: realistic or absurd geometry (NaN/inf/zero/negative increments and limits,
    0 to 100,000 beams), ranges mixing distances with every bad encoding. Beam counts up to 16 take their
    ranges straight from hypothesis; larger ones from a drawn seed and mix of bad values (keeps it fast)."""
    geometry = dict(
        angle_min=draw(mostly(st.floats(-3.25, 3.25, width=32), float32s)),
        angle_increment=draw(mostly(st.floats(-0.125, 0.125, width=32), float32s)),
        range_min=draw(mostly(st.floats(0.0, 0.5, width=32), float32s)),
        range_max=draw(mostly(st.floats(1.0, 32.0, width=32), float32s)),
    )
    small, usual, huge = st.integers(0, 16), st.integers(17, 2000), st.sampled_from([36_000, 100_000])
    beams = draw(st.sampled_from([small, small, usual, usual, usual, usual, huge]).flatmap(lambda s: s))
    if beams <= 16:
        rows = [draw(st.lists(float32s, min_size=beams, max_size=beams)) for _ in range(SCANS_PER_EXAMPLE)]
    else:
        rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
        bad_fraction = draw(st.floats(0.0, 1.0))
        rows = []
        for _ in range(SCANS_PER_EXAMPLE):
            ranges = rng.uniform(0.0, 12.0, beams).astype(np.float32)
            odd = rng.random(beams) < bad_fraction
            ranges[odd] = rng.choice(SPECIAL, int(odd.sum()))
            rows.append(ranges)
    scans = []
    for row in rows:
        msg = LaserScan(**geometry)
        msg.ranges = array("f", np.asarray(row, dtype=np.float32).tobytes())  # array: skips per-item checks
        scans.append(msg)
    return scans


coordinates = mostly(st.floats(-20.0, 20.0), st.sampled_from([math.nan, math.inf, -math.inf]))
odometry = st.builds(odom_message, coordinates, coordinates, st.floats(-4.0, 4.0))


def test_fuzz_scan_handler_every_command_finite_and_within_limits(ros_env, model, one_torch_thread):
    rclpy.init()
    node, recorder = in_process_navigator(model, goal_x=50.0, goal_y=0.0)  # never reached: poses stay near 0
    states: dict[str, int] = {}

    @settings(max_examples=EXAMPLES, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(scans=lidar_runs(), poses=st.lists(odometry, min_size=SCANS_PER_EXAMPLE, max_size=SCANS_PER_EXAMPLE))
    def one_lidar(scans: list[LaserScan], poses: list[Odometry]) -> None:
        for scan, odom in zip(scans, poses, strict=True):
            recorder.sent.clear()
            node.on_odom(odom)
            node.on_scan(scan)
            assert len(recorder.sent) == 1  # a goal is active: every scan gets an answer
            cmd = recorder.sent[0]
            assert within_limits(cmd.linear.x, cmd.angular.z), (cmd, node.supervisor.status())
            state = node.supervisor.status()["state"]
            states[state] = states.get(state, 0) + 1

    try:
        one_lidar()
    finally:
        node.destroy_node()
        rclpy.shutdown()
    print(f"fuzz: {sum(states.values())} scans, final states {states}")  # shown with pytest -rP
    assert sum(states.values()) >= EXAMPLES * SCANS_PER_EXAMPLE
    policy_ran = states.get("navigating", 0) + states.get("blocked", 0)
    assert min(policy_ran, states.get("error", 0)) >= 1000, states  # the policy path and the refusals

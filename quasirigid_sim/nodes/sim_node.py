"""``sim_node``: the live simulation on ROS 2 topics (a thin adapter over the core).

A wall-clock timer at ``publish_rate`` Hz advances the core by
``real_time_factor / publish_rate`` of simulation time per tick and publishes
the topic table of :mod:`quasirigid_sim.ros.messages`; simulation time drives
every stamp and ``/clock``. ``real_time_factor = 0`` runs as fast as possible
(steps of 1 / publish_rate, back to back).

The timer is a thread of its own on absolute deadlines rather than an rclpy
timer: rclpy's executor rebuilds its wait set on every wake-up, which at
100 Hz costs more CPU than the simulation and more jitter
(``benchmarks/bench_node.py`` measures both, with a subclass that overrides
:meth:`SimNode.start_stepping`). The executor (main thread) serves parameters
and services; a lock keeps the two from touching the integrator at once.

A telemetry sink that fails (a full disk) is stopped on its own: one error line, a
``recording_stopped`` event, its file kept whole up to its last chunk; the simulation,
the other sinks and publishing go on. Only the physics takes the blow-up path.

Parameters sent by the ROS 2 tools are read as those tools mean them
(:mod:`quasirigid_sim.ros.parameters`): a dump's ``null`` is "not set", a
string that is a ROS double is that double, and a parameter the node cannot
change (read-only, ``use_sim_time``) accepts the value it already has.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_srvs.srv import SetBool, Trigger

from ..core.analysis import Event, EventDetector, EventKind
from ..core.integrator import BlowUpError, Integrator, continued
from ..core.layout import P_WELL
from ..core.outputs import check_output
from ..core.parameters import ParameterError, SimParameters
from ..core.thermal import sample_thresholds
from ..ros import messages
from ..ros.lifecycle import run_node
from ..ros.parameters import (
    DECLARATION_BY_NAME,
    DECLARATIONS,
    MODEL_KEYS,
    RCLPY_PARAMETERS,
    READ_ONLY,
    RUNTIME,
    NodeParameter,
    check_type,
    ros_meaning,
    unchanged,
    validate_values,
)
from ..telemetry.sink import TelemetrySink, failure_text

NODE_NAME = "quasirigid_sim"
#: model parameters that the integrator takes on the very next step (from the declarations)
RUNTIME_MODEL_KEYS = frozenset(d.name for d in DECLARATIONS if d.applies == RUNTIME and d.name in MODEL_KEYS)


class LagMonitor:
    """Tells when the simulation falls behind the asked real-time factor (over WINDOW wall seconds)."""

    WINDOW = 2.0      # wall seconds per verdict
    TOLERANCE = 0.9   # reached / asked below this is falling behind
    REPEAT = 10.0     # at most one event per this many wall seconds

    def __init__(self) -> None:
        self._start: tuple[float, float] | None = None
        self._last_event = -float("inf")

    def restart(self, t: float | None) -> None:
        """Start a new window at simulation time ``t`` (None: at the next check)."""
        self._start = None if t is None else (time.perf_counter(), t)

    def check(self, t: float, real_time_factor: float) -> float | None:
        """The reached real-time factor if it fell behind over the last window, else None."""
        now = time.perf_counter()
        if self._start is None or real_time_factor <= 0 or t < self._start[1]:
            self._start = (now, t)
            return None
        wall0, t0 = self._start
        if now - wall0 < self.WINDOW:
            return None
        self._start = (now, t)
        reached = (t - t0) / (now - wall0)
        if reached >= self.TOLERANCE * real_time_factor or now - self._last_event < self.REPEAT:
            return None
        self._last_event = now
        return reached


class SimNode(Node):
    """The simulation node; see the module docstring and the README tables."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        for decl in DECLARATIONS:
            self._declare(decl)
        if self.get_parameter("use_sim_time").value:
            raise ParameterError("use_sim_time", True, RCLPY_PARAMETERS["use_sim_time"])   # → exit 2
        self._values = {d.name: check_type(d, self.get_parameter(d.name)) for d in DECLARATIONS}
        self._integrator = Integrator(validate_values(self._values))  # ParameterError → exit 2
        self._rate = float(self._values["publish_rate"])
        self._frame_id = str(self._values["frame_id"])
        self._topic_publishers = {t.name: self.create_publisher(t.msg_type, t.name, t.qos)
                                  for t in messages.TOPICS}
        self.sinks: list[TelemetrySink] = []
        self._open_sinks()
        self._builder = messages.MessageBuilder(self._frame_id)
        self._ticks = 0
        self._marker_every = max(1, round(self._rate / messages.MARKER_RATE))
        self._detector = EventDetector()
        self._paused = False
        self._blown_up = False     # stopped by a blow-up until ~/reset
        self._lag = LagMonitor()
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        self.create_service(Trigger, "~/reset", self._on_reset)
        self.create_service(SetBool, "~/pause", self._on_pause)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        params = self.params
        self.get_logger().info(
            f"simulating {params.model} model, d = {params.d.tolist()}, "
            f"gamma = {params.gamma.tolist()}, sigma = {params.sigma.tolist()}{thermal_text(params)} "
            f"at {self._rate:g} Hz, real_time_factor {self.real_time_factor:g}")
        self._publish_state()
        self._thread: threading.Thread | None = None
        self.start_stepping()

    def _declare(self, decl: NodeParameter) -> None:
        """Declare ``decl``, storing a start-up value for what it means (``null`` → not set).

        rcl reads a dump's ``null`` in a --params-file as the string "null"; the parameter is
        declared again with its meaning, so the node's own dump reads back as it was. A
        read-only parameter is declared writable first: only then can it be declared again.
        """
        descriptor = decl.descriptor()
        first = decl.descriptor()
        first.read_only = False
        given = self.declare_parameter(decl.name, decl.default, first)
        meant = ros_meaning(decl, given)
        if meant is given and not descriptor.read_only:
            return
        self.undeclare_parameter(decl.name)
        self.declare_parameter(decl.name, meant.value, descriptor, ignore_override=True)

    def start_stepping(self) -> None:
        """Start the stepping thread (a benchmark's subclass steps another way)."""
        self._thread = threading.Thread(target=self._run, name="sim_loop", daemon=True)
        self._thread.start()

    def stop_stepping(self) -> None:
        """Stop the stepping thread and wait for its last tick (bounded)."""
        self._stop.set()
        if self._thread is not None and self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)

    @property
    def real_time_factor(self) -> float:
        """Simulation time per wall time now (0: as fast as possible)."""
        return float(self._values["real_time_factor"])

    def _open_sinks(self) -> None:
        # every output is checked before any is opened: a refused start leaves existing files alone
        from ..telemetry.rerun_sink import parse_rerun_spec

        kind, target = parse_rerun_spec(str(self._values["rerun"]))
        overwrite = bool(self._values["overwrite"])
        path = str(self._values["record_mcap"])
        if path:
            check_output("record_mcap", path, overwrite)
        if kind == "save":
            check_output("rerun", target, overwrite)
        if path:
            from ..telemetry.recording import TopicRecorder

            resolved = {name: pub.topic_name for name, pub in self._topic_publishers.items()}
            self.sinks.append(TopicRecorder(path, resolved, overwrite=overwrite, name="record_mcap",
                                            params=self.params))
            self.get_logger().info(f"recording every published message to {path}")
        if kind != "off":
            from ..telemetry.rerun_sink import RerunSink

            self.sinks.append(RerunSink(str(self._values["rerun"]), self.params.mass,
                                        messages.unit_or_zero(self.params.angular_momentum), overwrite=overwrite))
            self.get_logger().info(f"rerun: {self._values['rerun']}")

    # --- parameters ------------------------------------------------------
    def _check_parameters(self, params: list[Parameter]) -> SetParametersResult:
        candidate = dict(self._values)
        try:
            for p in params:
                decl = DECLARATION_BY_NAME.get(p.name)
                if decl is None:   # rclpy's own (only in-process: the services answer them first)
                    raise ParameterError(p.name, p.value, RCLPY_PARAMETERS.get(
                        p.name, "a declared parameter of " + NODE_NAME))
                if p.type_ == Parameter.Type.NOT_SET:   # delete_parameters: the node needs every one
                    raise ParameterError(p.name, None, "not deletable" + (
                        "; set [] to go back to the isotropic / default form" if decl.optional else ""))
                candidate[p.name] = check_type(decl, p)
            new = validate_values(candidate, self._integrator.t)
            # the runtime ones also apply to the run going on now, whose other parameters may differ
            # until ~/reset (e.g. temperature 0 while it runs at S = 0, with a new S pending)
            if any(p.name in RUNTIME_MODEL_KEYS for p in params):
                continued(self.params, new)
        except ParameterError as err:
            return _refused(err)
        return SetParametersResult(successful=True)

    def set_parameters_atomically(self, parameter_list: list[Parameter]) -> SetParametersResult:
        """rclpy's (behind the parameter services), after reading what the ROS tools mean.

        An undeclared name is refused naming the declared ones (rclpy's reason leaves them out).
        A value the parameter already has is answered successful and changes nothing: so
        ``ros2 param load`` of a dump passes the read-only parameters and rclpy's own.
        A string is read by ROS's rules (:func:`ros_meaning`); its null is set as ``[]``,
        the node's "not set" (setting NOT_SET would delete the parameter).
        """
        to_set = []
        for p in parameter_list:
            if not self.has_parameter(p.name):
                known = ", ".join(d.name for d in DECLARATIONS)
                return _refused(ParameterError(p.name, p.value, f"a declared parameter of {NODE_NAME}: {known}"))
            decl = DECLARATION_BY_NAME.get(p.name)
            current = self.get_parameter(p.name)
            sent = p if decl is None else ros_meaning(decl, p)
            read_null = sent is not p and sent.type_ == Parameter.Type.NOT_SET
            if unchanged(current, sent) or (read_null and current.type_ == Parameter.Type.NOT_SET):
                continue
            if decl is None:
                return _refused(ParameterError(p.name, p.value, RCLPY_PARAMETERS.get(p.name, "its current value")))
            if decl.applies == READ_ONLY:
                return _refused(ParameterError(p.name, p.value, f"its start-up value {current.value!r} "
                                               "(read-only: fixed at start-up; restart the node to change it)"))
            to_set.append(Parameter(p.name, Parameter.Type.DOUBLE_ARRAY, []) if read_null else sent)
        if not to_set:
            return SetParametersResult(successful=True)
        return super().set_parameters_atomically(to_set)

    def _apply_parameters(self, params: list[Parameter]) -> None:
        with self._lock:
            self._apply_locked(params)

    def _apply_locked(self, params: list[Parameter]) -> None:
        for p in params:
            self._values[p.name] = check_type(DECLARATION_BY_NAME[p.name], p)
        names = {p.name for p in params}
        if names & RUNTIME_MODEL_KEYS:
            self._integrator.set_parameters(validate_values(self._values))
        pending = [n for n in names if DECLARATION_BY_NAME[n].applies != RUNTIME]
        if pending:
            self.get_logger().info(f"{', '.join(sorted(pending))} will apply at the next ~/reset")

    # --- services --------------------------------------------------------
    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        with self._lock:
            return self._reset_locked(response)

    def _reset_locked(self, response: Trigger.Response) -> Trigger.Response:
        self._integrator = Integrator(validate_values(self._values))
        self._detector.reset()
        self._blown_up = False
        self._publish_event(Event(EventKind.RESET, 0.0))
        self._publish_state()
        response.success = True
        response.message = f"reset to t = 0 ({self.params.model}, d = {self.params.d.tolist()})"
        return response

    def _on_pause(self, request: SetBool.Request, response: SetBool.Response) -> SetBool.Response:
        with self._lock:
            self._paused = bool(request.data)
        response.success = True
        response.message = f"{'paused' if self._paused else 'running'} at t = {self._integrator.t:.6g}"
        return response

    # --- stepping --------------------------------------------------------
    @property
    def params(self) -> SimParameters:
        """The parameters the simulation runs with now."""
        return self._integrator.params

    def guarded_tick(self) -> bool:
        """One tick; False once the context is shut down.

        Any failure but a sink's (stopped on its own, :meth:`_to_sinks`) takes the blow-up path.
        """
        try:
            self._tick()
        except Exception as err:
            if not self.context.ok():
                return False  # shut down in the middle of a publish (rclpy raises its RCLError)
            with self._lock:   # never a silent death of the loop: the typed blow-up path
                self._blow_up(f"internal error in the stepping loop: {type(err).__name__}: {err}",
                              self._integrator.t)
        return True

    def _run(self) -> None:
        period = 1.0 / self._rate
        deadline = time.perf_counter()
        while not self._stop.is_set() and self.context.ok():
            if not self.guarded_tick():
                return
            if self.real_time_factor == 0 and not self._paused and not self._blown_up:
                deadline = time.perf_counter()
                time.sleep(0)  # as fast as possible, but let the executor thread in
                continue
            deadline += period
            delay = deadline - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                deadline = time.perf_counter()  # overran: no burst of catch-up ticks

    def _tick(self) -> None:
        with self._lock:
            if self._paused or self._blown_up:
                self._lag.restart(None)
                return
            rtf = self.real_time_factor
            self._step((rtf if rtf > 0 else 1.0) / self._rate)
            reached = self._lag.check(self._integrator.t, rtf)
            if reached is not None:
                reason = (f"asked real_time_factor {rtf:g}, reached {reached:.3g} "
                          f"over the last {LagMonitor.WINDOW:g} s")
                self.get_logger().warning(f"falling behind: {reason}", throttle_duration_sec=10.0)
                self._publish_event(Event(EventKind.FALLING_BEHIND, self._integrator.t, reason=reason))

    def _step(self, dt: float) -> None:
        try:
            self._integrator.advance(self._integrator.t + dt)
        except BlowUpError as err:
            self._blow_up(err.reason, err.t)
            return
        self._publish_state()

    def _blow_up(self, reason: str, t: float) -> None:
        self._blown_up = True
        self.get_logger().error(f"simulation blew up at t = {t:.6g}: {reason}; stopped "
                                "publishing (call ~/reset to start again)")
        self._publish_event(Event(EventKind.BLOW_UP, t, reason=reason))

    def _publish_state(self) -> None:
        integ = self._integrator
        traj = integ.current()
        sample = messages.Sample.from_trajectory(traj, 0)
        if not sample.is_finite():
            self._blow_up("a published quantity became non-finite", integ.t)
            return
        self._ticks += 1
        with_markers = self._ticks % self._marker_every == 0 or self._ticks == 1
        built = self._builder.build(sample, with_markers)
        for name, msg in built.items():
            self._topic_publishers[name].publish(msg)
        self._to_sinks(lambda sink: sink.tick(sample, built))
        for event in self._detector.update(sample.t, float(traj.axis_alignment[0, 1]),
                                           float(traj.precession_angle[0]), *self._thresholds(sample.temperature)):
            self._publish_event(event)

    def _thresholds(self, temperature: float) -> tuple[float | None, float | None]:
        """(flip threshold, relaxed angle) at temperature T: raised to the thermal spread, as the
        summaries do (docs/physics.md, "Relaxed" and flips at T > 0); (None, None): the settings'."""
        if not self.params.thermal_noise:
            return None, None
        flip, angle, _, _ = sample_thresholds(self._detector.settings.as_array(), np.array([temperature]),
                                              self._integrator.packed[P_WELL])[0]
        return float(flip), float(angle)

    def _publish_event(self, event: Event) -> None:
        if event.kind in (EventKind.FLIP, EventKind.RELAXED):
            self.get_logger().info(messages.event_text(event))
        msg = messages.event_message(event)
        self._topic_publishers[messages.EVENTS.name].publish(msg)
        self._to_sinks(lambda sink: sink.event(event, msg, self._integrator.t))

    def _to_sinks(self, feed: Callable[[TelemetrySink], None]) -> None:
        """``feed`` every sink; one that fails is stopped, never the simulation."""
        for sink in list(self.sinks):
            if sink not in self.sinks:
                continue   # stopped meanwhile, by the event of another one's stop
            try:
                feed(sink)
            except Exception as err:
                self._stop_sink(sink, err)

    def _stop_sink(self, sink: TelemetrySink, err: Exception, publish: bool = True) -> None:
        """A failed sink: dropped, its output kept whole, one error line and (running) an event."""
        if sink not in self.sinks:
            return
        self.sinks.remove(sink)
        t = self._integrator.t
        reason = f"{sink.target}: {failure_text(err)}; {sink.abandon()}"
        self.get_logger().error(f"recording stopped at t = {t:.6g}: {reason}"
                                + ("; the simulation goes on" if publish else " (closing)"))
        if publish:
            self._publish_event(Event(EventKind.RECORDING_STOPPED, t, reason=reason))

    def close(self) -> None:
        """Stop stepping, then flush and close the telemetry writers (a failure: logged, never raised)."""
        self.stop_stepping()
        # a tick holds the lock: never close a sink in the middle of one (bounded, never a hang)
        locked = self._lock.acquire(timeout=5.0)
        try:
            for sink in list(self.sinks):
                try:
                    sink.close()
                except Exception as err:   # shutting down: the log line, no event
                    self._stop_sink(sink, err, publish=False)
            self.sinks.clear()
        finally:
            if locked:
                self._lock.release()


def thermal_text(params: SimParameters) -> str:
    """The thermal part of the start-up line ("" for the deterministic model)."""
    if not params.thermal_noise:
        return ""
    capacity = f", heat_capacity {params.heat_capacity:g}" if params.adiabatic else ""
    return f", {params.thermal} at T = {params.temperature:g}{capacity}, seed {params.seed}"


def _refused(err: ParameterError) -> SetParametersResult:
    return SetParametersResult(successful=False, reason=str(err))


def main(args: list[str] | None = None) -> int:
    """``ros2 run quasirigid_sim sim_node [--ros-args ...]``; exit 0 on Ctrl-C / SIGTERM."""
    return run_node(SimNode, "sim_node", args)


if __name__ == "__main__":
    sys.exit(main())

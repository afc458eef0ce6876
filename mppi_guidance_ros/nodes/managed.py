"""Managed (lifecycle) operation of every node: the ``lifecycle`` parameter and the ROS 2 node life cycle.

Every node of the package is a lifecycle node (``rclpy.lifecycle``'s state machine). The read-only parameter
``lifecycle`` says who drives it:

* ``false`` (the default; ``ros2 run`` as ever): the node configures and activates itself at start and has no
  lifecycle services;
* ``true``: the node starts *unconfigured* with the standard services (``~/change_state``, ``~/get_state``,
  ``~/get_available_states``, ``~/get_available_transitions``, ``~/get_transition_graph``: what ``ros2
  lifecycle`` and ``nav2_lifecycle_manager`` call) and waits for them.

What the states mean here:

* **configure** runs the node's preparation (:meth:`ManagedNode.when_configured`: the MPPI controller compiles
  its solver there, so that ``activate`` is immediate; a failure is a failed transition with the reason logged);
  parameters, publishers and subscriptions exist from construction, and parameters may be set in any state;
* **inactive** (unconfigured, inactive, finalized): the node's subscriptions and timers do nothing and its
  publishers send nothing, except ``/diagnostics``, which carries the state (value ``lifecycle``). The last
  message of a transient-local (latched) input such as ``path`` is kept and handed to the node when it becomes
  active, so that a path published before activation is not lost; so is the last message of a latched output
  (the target's ``path``, ``guidance/complete``), published at activation;
* **activate**: inputs and timers run, outputs are published;
* **deactivate**: the node's :meth:`ManagedNode.on_deactivating` runs first (the controllers publish one zero
  command: wings level), then nothing more is published;
* **cleanup**: back to unconfigured; the node's :meth:`ManagedNode.on_cleaned_up` forgets its stamp-bound run
  state as after a time-base reset (the controllers' inputs and warm start, the observer, the target's progress;
  the simulator keeps its vehicle where it is);
* **shutdown**: as deactivate where the node was active.

``nav2_lifecycle_manager`` also binds to its nodes with ``bond``, which is not packaged for Python here: run it with
``bond_timeout: 0.0`` (docs/NODES.md, "Managed nodes").
"""

from __future__ import annotations

import inspect
from typing import Callable

from rclpy._rclpy_pybind11 import RCLError
from rclpy.lifecycle import LifecycleNodeMixin, LifecycleState, TransitionCallbackReturn
from rclpy.qos import DurabilityPolicy

from .params import ParameterError, ParamSpec

def _takes_message_info(callback) -> bool:
    """Whether rclpy would call ``callback`` with the message and its MessageInfo (rclpy's own test)."""
    try:
        inspect.signature(callback).bind(object())
        return False
    except TypeError:
        return True


LIFECYCLE_SPEC = ParamSpec(
    "lifecycle", False, "managed node: start unconfigured and wait for the lifecycle transitions (configure, "
    "activate, deactivate, cleanup, shutdown) on ~/change_state, as nav2_lifecycle_manager sends them; false: "
    "configure and activate at start, no lifecycle services (structural)", read_only=True)


class ManagedNode(LifecycleNodeMixin):
    """The life cycle of a :class:`~.base.GuidanceNode` (module docstring). ``Node.__init__`` must have run."""

    def _init_lifecycle(self) -> None:
        p = self.declare_parameter(LIFECYCLE_SPEC.name, LIFECYCLE_SPEC.default, LIFECYCLE_SPEC.descriptor())
        if not isinstance(p.value, bool):   # pragma: no cover - rclpy refuses another type at declaration
            raise ParameterError(f"lifecycle: expected true or false, got {p.value!r}")
        self.managed = bool(p.value)
        # unmanaged: active from the start, as a plain node (construction may publish); the transitions to
        # active run once the node is built (activate_unmanaged)
        self.active = not self.managed
        self._prepare: list[Callable[[], None]] = []   # the configure steps, in order
        self._held = {}   # id(subscription callback) -> (callback, the last latched message while inactive)
        self._held_out = {}   # id(publisher) -> (publish, the last latched message while inactive)
        LifecycleNodeMixin.__init__(self, enable_communication_interface=self.managed)
        if self.managed:   # a transition the current state does not have: success false, as rclcpp answers
            srv = self._service_change_state
            srv.callback = self._safe_change_state(srv.callback)

    def _safe_change_state(self, change_state: Callable) -> Callable:
        def answer(request, response):
            try:
                return change_state(request, response)
            except RCLError as exc:   # (rclpy's mixin raises: "Transition is not registered")
                self.get_logger().warning(f"change_state {request.transition.id} "
                                          f"{request.transition.label!r} refused in state {self.lifecycle_state}: "
                                          f"{exc}")
                response.success = False
                return response
        return answer

    def destroy_node(self):
        """The node and its state machine, which holds the node's handle (without this the node stayed on the
        graph until the garbage collector took the state machine)."""
        out = super().destroy_node()
        sm = self.__dict__.get("_state_machine")
        if sm is not None:
            sm.destroy_when_not_in_use()
        return out

    @property
    def lifecycle_state(self) -> str:
        """``unconfigured``, ``inactive``, ``active``, ``finalized`` (or a transition's label)."""
        return self._state_machine.current_state[1]

    # -- what the node registers -------------------------------------------------------------------
    def when_configured(self, step: Callable[[], None]) -> None:
        """Run ``step`` at configure (again at every configure after a cleanup); unmanaged, now."""
        self._prepare.append(step)
        if not self.managed:
            step()

    def on_deactivating(self) -> None:
        """Called while the node is still active, before it stops publishing (nodes override)."""

    def on_cleaned_up(self) -> None:
        """Called at cleanup: forget the run state (the base: the time-base reset's)."""

    # -- gating (base.GuidanceNode's create_subscription, create_publisher, create_timer) -------------
    # Endpoints that rclpy creates for itself are not gated: those made in Node.__init__ (the parameter events'
    # publisher), before the life cycle exists, and the time source's /clock subscription.
    def _gates(self) -> bool:
        return "_prepare" in self.__dict__

    def gate_subscription(self, callback: Callable, qos_profile, topic: str) -> Callable:
        if not self._gates() or topic in ("/clock", "clock"):
            return callback
        latched = qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL

        def gate(*args):
            if self.active:
                return callback(*args)
            if latched:
                self._held[id(callback)] = (callback, args)
            return None
        if _takes_message_info(callback):   # rclpy passes the MessageInfo to a callback of two arguments
            return lambda msg, info: gate(msg, info)
        return lambda msg: gate(msg)

    def gate_timer(self, callback: Callable) -> Callable:
        if not self._gates():
            return callback

        def gate():
            if self.active:
                return callback()
            return None
        return gate   # (no arguments: the executors, the events executor too, call a timer's callback bare)

    def gate_publisher(self, pub, qos_profile):
        if not self._gates():
            return pub
        publish = pub.publish
        latched = getattr(qos_profile, "durability", None) == DurabilityPolicy.TRANSIENT_LOCAL

        def gated(msg):
            if self.active:
                publish(msg)
            elif latched:
                self._held_out[id(pub)] = (publish, msg)
        pub.publish = gated
        return pub

    # -- transitions -------------------------------------------------------------------------------
    def activate_unmanaged(self) -> None:
        """An unmanaged node, built: through configure and activate (its steps already ran), so that the state
        machine says active."""
        for trigger in (self.trigger_configure, self.trigger_activate):
            self._unmanaged_start = True
            try:
                ret = trigger()
            finally:
                self._unmanaged_start = False
            if ret != TransitionCallbackReturn.SUCCESS:   # pragma: no cover - nothing runs in these transitions
                raise RuntimeError(f"lifecycle: the start transitions failed ({ret})")

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        if getattr(self, "_unmanaged_start", False):
            return TransitionCallbackReturn.SUCCESS
        try:
            for step in self._prepare:
                step()
        except Exception as exc:  # noqa: BLE001 - a failed configure names its reason and stays unconfigured
            self.get_logger().error(f"configure failed: {type(exc).__name__}: {exc}")
            return TransitionCallbackReturn.FAILURE
        self.get_logger().info("configured")
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = True
        out, self._held_out = self._held_out, {}
        for publish, msg in out.values():   # the latched outputs' current values
            publish(msg)
        held, self._held = self._held, {}
        for callback, args in held.values():   # the latched inputs that came while inactive
            callback(*args)
        if self.managed:
            self.get_logger().info("active")
        return TransitionCallbackReturn.SUCCESS

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.on_deactivating()
        self.active = False
        self.get_logger().info("inactive")
        return TransitionCallbackReturn.SUCCESS

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.on_cleaned_up()
        self.get_logger().info("cleaned up (unconfigured)")
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        if self.active:
            self.on_deactivating()
        self.active = False
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.active = False
        self.get_logger().error(f"lifecycle error from {state.label}: unconfigured")
        return TransitionCallbackReturn.SUCCESS

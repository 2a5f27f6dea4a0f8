"""The one way a swarmnet node declares its parameters and runs: a table and ``run``.

Node-side module (imports rclpy). A node lists its parameters once, as a tuple of ``Param``,
and declares them in one call through ``Node.declare_parameters`` with a descriptor each
(description, range, read-only unless the node applies changes live)::

    PARAMETERS = (
        Param('rate_hz', 50.0, 'publish rate, Hz', low=1.0, high=500.0),
        Param('site', '', 'this site, e.g. ucla', choices=...),
    )

    class Talker(Node):
        def __init__(self, **kwargs):
            super().__init__('talker', **kwargs)
            values = declare(self, PARAMETERS)   # values.rate_hz, values['site']
            ...                                   # build every piece of state first
            ...                                   # then start threads (they may call back)

    def main(args=None):
        run(Talker, args)

``run`` has the shape of ros2/demos' talker. A start-up error (any ``SwarmnetError``, or
rclpy's parameter errors for a value out of range or of the wrong type) ends in one log line
naming the problem and exit status 1, never a traceback; Ctrl-C and an external shutdown end
quietly.
"""

from __future__ import annotations

import array
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
import os
import sys
import time
from typing import Any

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.context import Context
from rclpy.exceptions import ParameterException, ParameterUninitializedException
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.parameter import Parameter
from swarm_msgs_py.errors import ParameterError, SwarmnetError

_ARRAY_TYPES = (Parameter.Type.BOOL_ARRAY, Parameter.Type.INTEGER_ARRAY,
                Parameter.Type.DOUBLE_ARRAY, Parameter.Type.STRING_ARRAY,
                Parameter.Type.BYTE_ARRAY)


@dataclass(frozen=True)
class Param:
    """One parameter of a node's table.

    Attributes:
        name: Parameter name; dots make groups (``tls.ca``).
        default: Default value; its type is the parameter's type. For an array that may be
            empty, give the ``Parameter.Type`` (e.g. ``Parameter.Type.STRING_ARRAY``): the
            value is then ``[]`` unless overridden.
        description: What it is, with its unit.
        low: Smallest allowed value (int and float parameters), inclusive.
        high: Largest allowed value, inclusive.
        live: The node applies changes while it runs (otherwise the parameter is read-only).
        choices: Allowed values of a string parameter (checked at declaration).

    """

    name: str
    default: Any
    description: str
    low: float | None = None
    high: float | None = None
    live: bool = False
    choices: tuple[str, ...] = ()

    def descriptor(self) -> ParameterDescriptor:
        """Return the rcl descriptor: description, read-only flag, range."""
        descriptor = ParameterDescriptor(description=self._description(), read_only=not self.live)
        if (self.low is None) != (self.high is None):
            raise ParameterError(f'parameter table: {self.name} needs both low and high')
        if self.low is not None and self.high is not None:
            if isinstance(self.default, bool) or not isinstance(self.default, (int, float)):
                raise ParameterError(f'parameter table: {self.name} has a range but is not a '
                                     'number')
            if isinstance(self.default, int):
                descriptor.integer_range = [IntegerRange(
                    from_value=int(self.low), to_value=int(self.high), step=1)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(self.low), to_value=float(self.high), step=0.0)]
        return descriptor

    def _description(self) -> str:
        if self.choices:
            return f'{self.description} (one of: {", ".join(self.choices)})'
        return self.description


class Values(Mapping[str, Any]):
    """Declared parameter values by name; also as attributes where the name allows it."""

    def __init__(self, values: dict[str, Any]) -> None:
        self._values = values

    def __getitem__(self, name: str) -> Any:
        """Return the value of parameter ``name``."""
        return self._values[name]

    def __iter__(self) -> Iterator[str]:
        """Iterate over the parameter names, in table order."""
        return iter(self._values)

    def __len__(self) -> int:
        """Return the number of parameters."""
        return len(self._values)

    def __getattr__(self, name: str) -> Any:
        """Return the value of parameter ``name`` (``values.rate_hz``)."""
        try:
            return self._values[name]
        except KeyError:
            raise AttributeError(f'no parameter {name!r} in this table') from None


def declare(node: Node, table: Iterable[Param], namespace: str = '') -> Values:
    """Declare every parameter of ``table`` on ``node`` in one call; return their values.

    Raises:
        ParameterError: A value (given as an override) is out of its range, of the wrong type
            or not one of its choices; the message names the parameter and its range.

    """
    params = tuple(table)
    try:
        declared = node.declare_parameters(
            namespace, [(p.name, p.default, p.descriptor()) for p in params])
    except ParameterException as error:
        raise ParameterError(_explain(params, namespace, error)) from None
    values: dict[str, Any] = {}
    for param, parameter in zip(params, declared):
        value = parameter.value
        if value is None and param.default in _ARRAY_TYPES:
            value = []
        elif isinstance(value, (list, tuple, array.array)):
            value = list(value)
        if param.choices and value not in param.choices:
            raise ParameterError(f'parameter {parameter.name} is {value!r}; expected one of '
                                 f'{", ".join(param.choices)}')
        values[param.name] = value
    return Values(values)


def current(node: Node, names: Iterable[str]) -> dict[str, Any]:
    """Return the present values of the declared parameters ``names``, as ``declare`` does.

    An array parameter declared by type and never set reads as ``[]`` (rclpy calls it
    uninitialized); arrays come back as lists.
    """
    values: dict[str, Any] = {}
    for name in names:
        try:
            value = node.get_parameter(name).value
        except ParameterUninitializedException:
            value = []
        values[name] = list(value) if isinstance(value, (list, tuple, array.array)) else value
    return values


def _explain(params: Sequence[Param], namespace: str, error: ParameterException) -> str:
    """Name the parameter and its range in rclpy's terse declaration error."""
    text = str(error)
    for param in params:
        full = f'{namespace}.{param.name}' if namespace else param.name
        if full in text:
            if param.low is not None:
                return f'parameter {full} is out of its range [{param.low}, {param.high}] ' \
                       f'or of the wrong type: {text}'
            return f'parameter {full} is invalid: {text}'
    return f'parameters: {text}'


def _spin(node: Node, executor: Executor) -> None:
    try:
        executor.add_node(node)
        executor.spin()
    except RuntimeError:
        # A SIGINT that lands inside one of rclpy's C++ calls comes out as a RuntimeError
        # ("Unable to convert call argument"), and rclpy's signal thread shuts the context
        # down moments later: that is stopping, not a failure. Otherwise it is a real error.
        if not _shuts_down_soon(node.context):
            raise


_SIGNAL_GRACE_S = 1.0


def _shuts_down_soon(context: Context) -> bool:
    """Return whether ``context`` is shut down, or is within a second (bounded poll)."""
    deadline = time.monotonic() + _SIGNAL_GRACE_S
    while context.ok():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def quiet_half_built_tasks(unraisable: Any) -> None:
    """``sys.unraisablehook`` for ``run``: silence one known rclpy message, pass on the rest.

    A Ctrl-C that lands inside rclpy's ``Task.__init__`` (the executor wrapping a callback)
    leaves a Task without ``_exception``; when it is collected, ``Future.__del__`` fails with
    an AttributeError that Python prints as "Exception ignored in" (rclpy 7.1.6). Nothing is
    lost (the node is stopping, the callback never ran), so that one case is not printed;
    every other unraisable exception goes to Python's default hook.
    """
    function = unraisable.object
    if (isinstance(unraisable.exc_value, AttributeError)
            and getattr(function, '__module__', '') == 'rclpy.task'
            and getattr(function, '__qualname__', '') == 'Future.__del__'):
        return
    sys.__unraisablehook__(unraisable)


def run(node_factory: Callable[[], Node], args: list[str] | None = None) -> None:
    """Run one node until Ctrl-C or shutdown: the ``main`` of every swarmnet node.

    Args:
        node_factory: The node class (or a callable that builds the node).
        args: Command-line arguments for ``rclpy.init`` (None: ``sys.argv``).

    A start-up error is logged on one line and ends the process with status 1. A Ctrl-C
    while the node is being built ends it as one while it runs: rclpy's handler shuts the
    context down, and the constructor's next rcl call fails for that alone.
    """
    program = os.path.basename(sys.argv[0]) or 'node'
    sys.unraisablehook = quiet_half_built_tasks
    rclpy.init(args=args)
    executor: Executor | None = None
    try:
        # The executor first: built once the node runs, a Ctrl-C in its constructor would
        # leave a half-built executor whose __del__ prints a traceback.
        executor = SingleThreadedExecutor()
        try:
            node = node_factory()
        except (SwarmnetError, ParameterException) as error:
            rclpy.logging.get_logger(program).fatal(f'cannot start: {error}')
            raise SystemExit(1) from None
        except _rclpy.RCLError:
            if rclpy.ok():
                raise
            return  # A Ctrl-C while starting: its shutdown left the constructor no context.
        try:
            _spin(node, executor)
        finally:
            node.destroy_node()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=2.0)  # Bounded: a node stops within 2 s.
        rclpy.try_shutdown()

"""The bridge's Parameters capability: Foxglove parameters forwarded to the nodes' services.

Names as ``foxglove_bridge`` gives them: ``<ns>/<node>.<parameter>`` (``/controller.kg``), for
the loop's nodes (:data:`PARAM_NODES`) in the bridge's namespace.  A get or set goes to the
node's own parameter services, so its validation applies; a value of the wrong type is
refused before it reaches the node.  A refused set answers with the old value and a
Foxglove status message with the reason.  Client input is never trusted: a request naming
more than :data:`MAX_NAMES` parameters, an unknown node or a malformed name is answered with
an error status and counted (``bad_requests``).

:class:`ParameterForwarding` is a mixin of :class:`~servo_ros.nodes.bridge.Bridge`: its
``on_get_parameters`` / ``on_set_parameters`` are the SDK listener's callbacks (the SDK's
threads), and it reaches the nodes through the bridge's executor (:meth:`_call`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import foxglove
from foxglove import Parameter
from foxglove.websocket import StatusLevel
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter as RosParameter
from rclpy.parameter import parameter_value_to_python

from servo_ros.core.schema import NODES
from servo_ros.errors import ConfigError
from servo_ros.interface import resolve

__all__ = ['MAX_NAMES', 'PARAM_NODES', 'ParameterForwarding', 'coerce', 'to_foxglove']

MAX_NAMES = 1000
"""Largest number of parameter names one request may hold."""
PARAM_NODES = tuple(n for n in NODES if n != 'bridge')
"""The nodes whose parameters the bridge serves (each in the bridge's namespace)."""


def to_foxglove(name: str, value: Any) -> Parameter:
    """A Foxglove parameter of a ROS value (doubles keep their type when whole)."""
    if isinstance(value, float):
        return Parameter(name, value=value, type=foxglove.ParameterType.Float64)
    if isinstance(value, list | tuple) and value and all(isinstance(v, float) for v in value):
        return Parameter(name, value=list(value), type=foxglove.ParameterType.Float64Array)
    if isinstance(value, bytes | bytearray):
        return Parameter(name, value=str(list(value)))
    if isinstance(value, list | tuple):
        return Parameter(name, value=list(value))
    return Parameter(name, value=value)


def coerce(name: str, kind: int, value: Any) -> RosParameter:
    """``value`` from a client as a ROS parameter of type ``kind`` (ConfigError if not one)."""
    t = ParameterType
    ok = True
    if kind == t.PARAMETER_DOUBLE:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
        value = float(value) if ok else value
        ok = ok and math.isfinite(value)
    elif kind == t.PARAMETER_INTEGER:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif kind == t.PARAMETER_BOOL:
        ok = isinstance(value, bool)
    elif kind == t.PARAMETER_STRING:
        ok = isinstance(value, str)
    elif kind == t.PARAMETER_DOUBLE_ARRAY:
        ok = isinstance(value, list) and all(
            isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
            for v in value
        )
        value = [float(v) for v in value] if ok else value
    else:
        ok = False
    if not ok:
        msg = f'parameter {name!r}: {value!r} is not a value of its type (ROS type {kind})'
        raise ConfigError(msg)
    typed: RosParameter = RosParameter.from_parameter_msg(
        RosParameter(name.rpartition('.')[2], value=value).to_parameter_msg()
    )
    return typed


class ParameterForwarding:
    """Mixin: the Parameters capability of the bridge (see the module docstring).

    The class using it provides the namespace, the server, the counters and the executor
    hand-off; they are declared here for the type checker.
    """

    if TYPE_CHECKING:  # provided by the node that mixes this in
        _ns: str
        server: Any

        def count(self, name: str, n: int = 1) -> None: ...
        def get_node_names(self) -> list[str]: ...
        def _bad(self, text: str) -> None: ...
        def _call(self, start: Callable[[], Any], what: str) -> Any: ...
        def _when_ready(self, node: str, method: str, *args: Any) -> Any: ...

    def _split(self, full: str) -> tuple[str, str]:
        """``/controller.kg`` -> (``controller``, ``kg``); ValueError if not one of ours."""
        prefix = resolve('', self._ns).rstrip('/') + '/'
        if not isinstance(full, str) or not full.startswith(prefix) or '.' not in full:
            msg = f'parameter name {full!r} is not {prefix}<node>.<parameter>'
            raise ValueError(msg)
        node, _, pname = full[len(prefix) :].partition('.')
        if node not in PARAM_NODES or not pname:
            msg = f'parameter name {full!r}: no such node (known: {", ".join(PARAM_NODES)})'
            raise ValueError(msg)
        return node, pname

    def _fqn(self, node: str, pname: str) -> str:
        return f'{resolve(node, self._ns)}.{pname}'

    def _get(self, node: str, names: Sequence[str] | None) -> dict[str, Any]:
        """``{name: (type, value)}`` of a node's parameters (all of them for None)."""
        if names is None:
            res = self._call(lambda: self._when_ready(node, 'list_parameters'), f'/{node} list')
            names = list(res.result.names)
        if not names:
            return {}
        res = self._call(
            lambda: self._when_ready(node, 'get_parameters', list(names)), f'/{node} get'
        )
        return {
            n: (m.type, parameter_value_to_python(m))
            for n, m in zip(names, res.values, strict=False)
        }

    def _present(self, node: str) -> bool:
        return node in self.get_node_names() if node else False

    def on_get_parameters(
        self, client: Any, param_names: list[str], request_id: str | None = None
    ) -> list[Parameter]:
        self.count('parameter_gets')
        try:
            if len(param_names) > MAX_NAMES:
                self._bad(f'getParameters: {len(param_names)} names, at most {MAX_NAMES}')
                return []
            wanted: dict[str, list[str] | None] = {}
            if not param_names:
                wanted = {n: None for n in PARAM_NODES if self._present(n)}
            for full in param_names:
                try:
                    node, pname = self._split(full)
                except ValueError as exc:
                    self._bad(str(exc))
                    continue
                lst = wanted.setdefault(node, [])
                if lst is not None:
                    lst.append(pname)
            out = []
            for node, names in wanted.items():
                try:
                    values = self._get(node, names)
                except (TimeoutError, RuntimeError) as exc:
                    self._bad(str(exc))
                    continue
                for pname, (kind, value) in values.items():
                    if kind != ParameterType.PARAMETER_NOT_SET:
                        out.append(to_foxglove(self._fqn(node, pname), value))
            return out
        except Exception as exc:  # never let a client request take the bridge down
            self._bad(f'getParameters failed: {exc}')
            return []

    def on_set_parameters(
        self, client: Any, parameters: list[Parameter], request_id: str | None = None
    ) -> list[Parameter]:
        self.count('parameter_sets')
        out: list[Parameter] = []
        try:
            if len(parameters) > MAX_NAMES:
                self._bad(f'setParameters: {len(parameters)} parameters, at most {MAX_NAMES}')
                return []
            for p in parameters:
                out += self._set_one(p)
        except Exception as exc:  # never let a client request take the bridge down
            self._bad(f'setParameters failed: {exc}')
        return out

    def _refused(self, full: str, why: object) -> None:
        self.count('parameter_sets_refused')
        if self.server is not None:
            self.server.publish_status(f'{full}: refused: {why}', StatusLevel.Warning)

    def _set_one(self, p: Parameter) -> list[Parameter]:
        try:
            node, pname = self._split(p.name)
        except ValueError as exc:
            self._bad(str(exc))
            return []
        full = self._fqn(node, pname)
        try:
            current = self._get(node, [pname])
        except (TimeoutError, RuntimeError) as exc:
            self._bad(str(exc))
            return []
        kind, old = current.get(pname, (ParameterType.PARAMETER_NOT_SET, None))
        if kind == ParameterType.PARAMETER_NOT_SET:
            self._bad(f'{full}: no such parameter')
            return []
        try:
            param = coerce(pname, kind, p.get_value())
        except (ConfigError, ValueError, TypeError) as exc:
            self._refused(full, exc)
            return [to_foxglove(full, old)]
        res = self._call(lambda: self._when_ready(node, 'set_parameters', [param]), f'/{node} set')
        r = res.results[0] if res.results else None
        if r is None or not r.successful:
            self._refused(full, r.reason if r is not None else 'no result')
        _, new = self._get(node, [pname]).get(pname, (kind, old))
        return [to_foxglove(full, new)]

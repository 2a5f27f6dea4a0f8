"""Parameter declaration helpers for this package's nodes: every parameter gets a descriptor.

Node-side module (imports rclpy).
"""

from __future__ import annotations

from typing import Any

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                ParameterType)
from rclpy.node import Node
from rclpy.parameter import Parameter


def declare_float(node: Node, name: str, default: float, description: str, low: float,
                  high: float, read_only: bool = False) -> float:
    """Declare a double parameter limited to [low, high]; return its value."""
    descriptor = ParameterDescriptor(
        description=description, type=ParameterType.PARAMETER_DOUBLE, read_only=read_only,
        floating_point_range=[FloatingPointRange(from_value=low, to_value=high)])
    return float(node.declare_parameter(name, float(default), descriptor).value)


def declare_int(node: Node, name: str, default: int, description: str, low: int, high: int,
                read_only: bool = True) -> int:
    """Declare an integer parameter limited to [low, high]; return its value."""
    descriptor = ParameterDescriptor(
        description=description, type=ParameterType.PARAMETER_INTEGER, read_only=read_only,
        integer_range=[IntegerRange(from_value=low, to_value=high, step=1)])
    return int(node.declare_parameter(name, int(default), descriptor).value)


def declare_string(node: Node, name: str, default: str, description: str,
                   read_only: bool = True) -> str:
    """Declare a string parameter; return its value."""
    descriptor = ParameterDescriptor(description=description,
                                     type=ParameterType.PARAMETER_STRING, read_only=read_only)
    return str(node.declare_parameter(name, default, descriptor).value)


def declare_bool(node: Node, name: str, default: bool, description: str,
                 read_only: bool = True) -> bool:
    """Declare a boolean parameter; return its value."""
    descriptor = ParameterDescriptor(description=description,
                                     type=ParameterType.PARAMETER_BOOL, read_only=read_only)
    return bool(node.declare_parameter(name, default, descriptor).value)


def declare_array(node: Node, name: str, default: list[Any], kind: int, description: str,
                  read_only: bool = True) -> list[Any]:
    """Declare an array parameter of ``kind`` (a ParameterType); return its value as a list."""
    descriptor = ParameterDescriptor(description=description, type=kind, read_only=read_only)
    # An empty list would be declared as a byte array: declare the type instead.
    initial: Any = default if default else Parameter.Type(kind)
    value = node.declare_parameter(name, initial, descriptor).value
    return list(value) if value is not None else []

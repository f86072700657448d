"""Scenario paths into the raw TOML tables of a scenario, and the small expressions of
``[derive]``.

A path is dotted: ``plant.Vehicle.m``, ``controller.parameters.K_max``, ``driver.lc_duration``.
In an array of tables a segment is either a 1-based index, ``driver.event[1].at_time`` (the
loader's messages count the same way), or the ``id`` of an element: ``traffic.left.speed``.
Setting a value creates missing tables (``plant.Vehicle`` need not exist in the scenario);
array elements must exist.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Mapping
from typing import Any

_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


class PathError(ValueError):
    """A path that does not fit the scenario's tables (the message says where it stops)."""


def split_path(path: str) -> list[str | int]:
    """``"driver.event[1].at_time"`` -> ``["driver", "event", 0, "at_time"]`` (0-based)."""
    out: list[str | int] = []
    if not isinstance(path, str) or not path:
        raise PathError(f"{path!r} is not a dotted scenario path")
    for seg in path.split("."):
        m = _SEGMENT.match(seg)
        if not m:
            raise PathError(f"{path!r}: bad segment {seg!r} (name or name[index], index from 1)")
        out.append(m.group(1))
        for idx in re.findall(r"\[(\d+)\]", m.group(2)):
            if int(idx) < 1:
                raise PathError(f"{path!r}: indices count from 1")
            out.append(int(idx) - 1)
    return out


def _child(node: Any, key: str | int, path: str, create: bool) -> Any:
    if isinstance(key, int):
        if not isinstance(node, list):
            raise PathError(f"{path!r}: [{key + 1}] indexes something that is not an array")
        if key >= len(node):
            raise PathError(f"{path!r}: index [{key + 1}] but the array has {len(node)} elements")
        return node[key]
    if isinstance(node, list):  # array of tables: select by id
        for item in node:
            if isinstance(item, Mapping) and item.get("id") == key:
                return item
        ids = [str(i.get("id")) for i in node if isinstance(i, Mapping) and "id" in i]
        raise PathError(f"{path!r}: no element with id {key!r} (ids: {', '.join(ids) or 'none'})")
    if not isinstance(node, dict):
        raise PathError(f"{path!r}: {key!r} is inside a value, not a table")
    if key not in node:
        if not create:
            raise PathError(f"{path!r}: the scenario has no {key!r} here")
        node[key] = {}
    return node[key]


def get_path(data: Mapping[str, Any], path: str) -> Any:
    keys = split_path(path)
    node: Any = data
    for k in keys:
        node = _child(node, k, path, create=False)
    return node


def set_path(data: dict[str, Any], path: str, value: Any) -> None:
    """Set ``value`` at ``path`` in ``data`` (modified in place)."""
    keys = split_path(path)
    node: Any = data
    for k in keys[:-1]:
        node = _child(node, k, path, create=True)
    last = keys[-1]
    if isinstance(last, int):
        if not isinstance(node, list) or last >= len(node):
            raise PathError(f"{path!r}: index [{last + 1}] out of range")
        node[last] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise PathError(f"{path!r}: cannot set {last!r} inside a {type(node).__name__}")


# -- expressions ([derive]) ---------------------------------------------------------------------
_BINOPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b,
           ast.Mult: lambda a, b: a * b, ast.Div: lambda a, b: a / b}


_ALLOWED = (ast.Expression, ast.BinOp, ast.UnaryOp, ast.Constant, ast.Name, ast.Attribute,
            ast.Subscript, ast.Load, ast.USub, ast.UAdd, *_BINOPS)
#: longest ``[derive]`` expression and deepest nesting (operators, parentheses) accepted:
#: Python's parser and the evaluator recurse, so a 10 000-deep expression must be refused
#: before either sees it
MAX_EXPRESSION_CHARS = 1000
MAX_EXPRESSION_DEPTH = 100


def _shown(text: str) -> str:
    """The expression as quoted in a message (a long one cut, so one line stays readable)."""
    return repr(text) if len(text) <= 60 else repr(text[:57] + "...")


def _depth(tree: ast.AST) -> int:
    """Nesting depth of ``tree``, measured without recursion."""
    deepest, stack = 0, [(tree, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        stack.extend((c, d + 1) for c in ast.iter_child_nodes(node))
    return deepest


def _expr_path(node: ast.AST) -> str | None:
    """``ego.speed`` / ``driver.event[1].at_time`` written in an expression, as a path."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        base = _expr_path(node.value)
        return None if base is None else f"{base}.{node.attr}"
    if isinstance(node, ast.Subscript) and isinstance(node.slice, ast.Constant):
        base = _expr_path(node.value)
        idx = node.slice.value
        return None if base is None or not isinstance(idx, int) else f"{base}[{idx}]"
    return None


def check_expression(text: str) -> ast.Expression:
    """Parse an arithmetic expression (numbers, + - * /, parentheses, names, paths) of at
    most :data:`MAX_EXPRESSION_CHARS` characters and :data:`MAX_EXPRESSION_DEPTH` levels."""
    if len(text) > MAX_EXPRESSION_CHARS:
        raise PathError(f"{_shown(text)}: {len(text)} characters; an expression has at most "
                        f"{MAX_EXPRESSION_CHARS}")
    try:
        tree = ast.parse(text, mode="eval")
    except SyntaxError as e:
        raise PathError(f"{_shown(text)}: not an expression ({e.msg})") from None
    except (RecursionError, MemoryError):  # the parser's own stack: nesting far too deep
        raise PathError(f"{_shown(text)}: nested too deeply (at most "
                        f"{MAX_EXPRESSION_DEPTH} levels)") from None
    depth = _depth(tree)
    if depth > MAX_EXPRESSION_DEPTH:
        raise PathError(f"{_shown(text)}: nested {depth} levels deep; at most "
                        f"{MAX_EXPRESSION_DEPTH} (operators and parentheses)")
    for node in ast.walk(tree):
        ok = isinstance(node, _ALLOWED)
        if not ok:
            raise PathError(f"{_shown(text)}: only numbers, + - * /, parentheses, sweep "
                            "variable names and scenario paths are allowed (found "
                            f"{type(node).__name__})")
    return tree


def evaluate(text: str, names: Mapping[str, float], data: Mapping[str, Any]) -> float:
    """Value of ``text``: a name is a sweep variable, else a path into the scenario ``data``."""
    tree = check_expression(text)

    def ev(node: ast.AST) -> float:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, int | float):
                raise PathError(f"{_shown(text)}: {node.value!r} is not a number")
            return float(node.value)
        if isinstance(node, ast.UnaryOp):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.BinOp):
            return _BINOPS[type(node.op)](ev(node.left), ev(node.right))
        path = _expr_path(node)
        if path is None:
            raise PathError(f"{_shown(text)}: cannot read {ast.unparse(node)!r}")
        if path in names:
            return float(names[path])
        v = get_path(data, path)
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise PathError(f"{_shown(text)}: {path} is {v!r}, not a number")
        return float(v)

    return ev(tree)

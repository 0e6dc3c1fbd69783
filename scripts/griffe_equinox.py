"""A Griffe extension for the API reference (mkdocs.yml): Equinox fields as users see them.

An ``eqx.Module`` declares its fields as class annotations, often ``eqx.field(static=True,
default=...)`` and often filled in by a custom ``__init__``; Griffe would show the field
wrapper or the ``__init__`` expression (``_as_matrix('stiffness K', stiffness, n)``) as
the attribute's value. This extension shows, for every attribute of a class, the value
written in the class body: a field's ``default=`` where it has one, nothing for a field
without a default or an attribute only assigned in ``__init__``. Module constants and
enum codes keep their values.
"""

from __future__ import annotations

import ast

import griffe

_FIELD_CALLS = {"field", "eqx.field", "equinox.field", "dataclasses.field"}


def _class_values(node: ast.ClassDef) -> dict:
    """Name -> source of the value given in the class body (None: a field without default)."""
    values = {}
    for stmt in node.body:
        if isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name):
            targets, value = [stmt.target], stmt.value
        elif isinstance(stmt, ast.Assign):
            targets, value = [t for t in stmt.targets if isinstance(t, ast.Name)], stmt.value
        else:
            continue
        if value is None:
            continue
        if isinstance(value, ast.Call) and ast.unparse(value.func) in _FIELD_CALLS:
            default = next((kw.value for kw in value.keywords if kw.arg == "default"), None)
            text = None if default is None else ast.unparse(default)
        else:
            text = ast.unparse(value)
        for target in targets:
            values[target.id] = text
    return values


class EquinoxFields(griffe.Extension):
    """Attribute values of classes: the class body's default, never ``__init__``'s code."""

    def on_class_members(self, *, node, cls: griffe.Class, **kwargs) -> None:
        if not isinstance(node, ast.ClassDef):  # a class found by inspection: leave it
            return
        values = _class_values(node)
        for name, member in cls.members.items():
            if member.is_alias or not member.is_attribute or "property" in member.labels:
                continue
            member.value = values.get(name)


def _classes(obj):
    for member in obj.members.values():
        if member.is_alias:
            continue
        if member.is_class:
            yield member
            yield from _classes(member)
        elif member.is_module:
            yield from _classes(member)


def _has_init(cls: griffe.Class) -> bool:
    try:
        mro = [cls, *cls.mro()]
    except ValueError:
        mro = [cls]
    return any("__init__" in c.members for c in mro)


def _runtime_signature(cls: griffe.Class):
    """The ``__init__`` parameters Equinox generated for ``cls`` (imported), or None."""
    import dataclasses
    import importlib
    import inspect

    try:
        import equinox as eqx

        obj = importlib.import_module(cls.module.path)
        for part in cls.path[len(cls.module.path) + 1:].split("."):
            obj = getattr(obj, part)
        if not (isinstance(obj, type) and issubclass(obj, eqx.Module)):
            return None
        sig = inspect.signature(obj)
        factories = {f.name: f.default_factory for f in dataclasses.fields(obj)
                     if f.default_factory is not dataclasses.MISSING}
    except Exception:  # noqa: BLE001  (anything that cannot be imported keeps no signature)
        return None
    params = [griffe.Parameter("self", kind=griffe.ParameterKind.positional_or_keyword)]
    for p in sig.parameters.values():
        if p.name in factories:
            default = f"{getattr(factories[p.name], '__name__', 'factory')}()"
        elif p.default is inspect.Parameter.empty:
            default = None
        else:
            default = repr(p.default)
        annotation = None if p.annotation is inspect.Parameter.empty else p.annotation
        if annotation is not None and not isinstance(annotation, str):
            annotation = inspect.formatannotation(annotation)
        params.append(griffe.Parameter(p.name, annotation=annotation, default=default,
                                       kind=griffe.ParameterKind(p.kind.description)))
    return params


class EquinoxInit(griffe.Extension):
    """Give every Equinox module without an ``__init__`` of its own the signature Equinox
    generates for it (its fields, in order, with their defaults), as Griffe does for
    ``@dataclass`` classes: the API reference then shows how to construct it."""

    def on_package(self, *, pkg: griffe.Module, **kwargs) -> None:
        # Decided before any is added: a base given an __init__ here must not hide the
        # generated __init__ of its subclasses.
        for cls in [c for c in _classes(pkg) if not _has_init(c)]:
            params = _runtime_signature(cls)
            if params is None:
                continue
            init = griffe.Function("__init__", lineno=0, endlineno=0, parent=cls,
                                   parameters=griffe.Parameters(*params), returns="None")
            cls.set_member("__init__", init)

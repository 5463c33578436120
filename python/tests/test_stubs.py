"""The type stubs match the native module: every public name is stubbed, every stubbed function and method has the
runtime's parameters (names, kinds, defaults), and everything public has a docstring."""

import ast
import inspect
import pathlib

import posemble
import posemble._posemble as native

STUB = pathlib.Path(posemble.__file__).with_name("_posemble.pyi")


def stub_functions():
    """name → ast.FunctionDef for the stub's functions, and "Engine.name" for the class's methods."""
    tree = ast.parse(STUB.read_text())
    out = {}
    for node in tree.body:
        if isinstance(node, ast.FunctionDef):
            out[node.name] = node
        elif isinstance(node, ast.ClassDef) and node.name == "Engine":
            for item in node.body:
                if isinstance(item, ast.FunctionDef):
                    out[f"Engine.{item.name}"] = item
    return out


def stub_params(fn):
    """(name, kind, default source) of a stub function's parameters, self dropped."""
    a = fn.args
    params = []
    positional = a.posonlyargs + a.args
    defaults = [None] * (len(positional) - len(a.defaults)) + [ast.unparse(d) for d in a.defaults]
    for p, d in zip(positional, defaults):
        params.append((p.arg, "positional", d))
    for p, d in zip(a.kwonlyargs, a.kw_defaults):
        params.append((p.arg, "keyword", None if d is None else ast.unparse(d)))
    return [p for p in params if p[0] != "self"]


def runtime_params(obj):
    out = []
    for p in inspect.signature(obj).parameters.values():
        kind = "keyword" if p.kind == p.KEYWORD_ONLY else "positional"
        default = None if p.default is p.empty else repr(p.default)
        out.append((p.name, kind, default))
    return [p for p in out if p[0] != "self"]


def test_every_public_name_is_stubbed_and_documented():
    stubs = stub_functions()
    text = STUB.read_text()
    for name in dir(native):
        if name.startswith("_"):
            continue
        obj = getattr(native, name)
        assert f"def {name}(" in text or f"class {name}" in text, name
        assert obj.__doc__ and len(obj.__doc__) > 20, name
        if callable(obj) and not isinstance(obj, type):
            assert name in stubs
    for name in ("estimate", "surface", "member_keys"):
        assert getattr(posemble.Engine, name).__doc__
    assert posemble.calibration.metrics.__doc__ and posemble.calibration.reliability.__doc__


def test_stub_signatures_match_the_runtime():
    for name, fn in stub_functions().items():
        if name.startswith("Engine."):
            attr = name.split(".", 1)[1]
            if attr == "__init__":
                obj = posemble.Engine
            else:
                obj = getattr(posemble.Engine, attr)
                if isinstance(obj, property) or not callable(obj) or type(obj).__name__ == "getset_descriptor":
                    continue
        else:
            obj = getattr(native, name)
        stub, runtime = stub_params(fn), runtime_params(obj)
        assert [p[:2] for p in stub] == [p[:2] for p in runtime], name
        # PyO3 writes defaults it cannot spell (tuples) as `...`: the stub must then give one.
        runtime = [(n, k, s[2] if d == "Ellipsis" and s[2] is not None else d) for (n, k, d), s in zip(runtime, stub)]
        assert stub == runtime, name

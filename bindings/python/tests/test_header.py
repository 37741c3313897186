"""The ctypes declarations of dmat._ffi against include/dmat.h: every
function (name, return type, each parameter's type in order), every struct
field (name, type, order), every enum constant and the ABI version. Any
change to the header that the Python side does not follow fails here."""

from __future__ import annotations

import ctypes
import re
from typing import Dict, List, Tuple

import pytest

import dmat
from dmat import _ffi

from conftest import HEADER

_SCALARS = {
    "uint32_t": ctypes.c_uint32,
    "uint64_t": ctypes.c_uint64,
    "size_t": ctypes.c_size_t,
    "float": ctypes.c_float,
    "DmatStatus": ctypes.c_uint32,
    "DmatAgent": ctypes.c_uint32,
    "DmatAttack": ctypes.c_uint32,
    "DmatBackend": ctypes.c_uint32,
    "DmatStart": ctypes.c_uint32,
    "DmatFlaReading": ctypes.c_uint32,
}


def _header_text(path=HEADER) -> str:
    text = path.read_text()
    text = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def c_to_ctypes(decl: str, scalars=None, types=None):
    """The ctypes type of a C type as the header spells it: `scalars` (C
    name -> ctypes scalar) and `types` (C name -> opaque handle or struct)
    default to dmat.h's."""
    scalars = _SCALARS if scalars is None else scalars
    if types is None:
        types = {"DmatRuntime": _ffi.DmatRuntime, "DmatChain": _ffi.DmatChain, **_ffi.STRUCTS}
    decl = " ".join(decl.replace("*", " * ").split())
    stars = decl.count("*")
    base = decl.replace("*", "").replace("const", "").replace("struct", "").strip()
    if base == "void" and stars == 0:
        return None
    if base == "char" and stars == 1:
        return ctypes.c_char_p
    if base in scalars:
        t = scalars[base]
    elif base in types:
        t = types[base]
    else:
        raise AssertionError(f"the test does not know the C type {decl!r}")
    for _ in range(stars):
        t = ctypes.POINTER(t)
    return t


def _split_decl(p: str) -> Tuple[str, str]:
    m = re.match(r"^(.*?)(\w+)\s*$", p.strip(), flags=re.S)
    assert m, p
    return m.group(1).strip(), m.group(2)


def header_functions(path=HEADER) -> Dict[str, Tuple[str, List[Tuple[str, str]]]]:
    out = {}
    for m in re.finditer(r"^([A-Za-z_][\w \t*]*?)\b(dmat_\w+)\s*\(([^)]*)\)\s*;", _header_text(path),
                         flags=re.M):
        ret, name, params = m.group(1).strip(), m.group(2), m.group(3).strip()
        plist = [] if params in ("", "void") else [_split_decl(p) for p in params.split(",")]
        out[name] = (ret, plist)
    return out


def header_structs(path=HEADER) -> Dict[str, List[Tuple[str, str]]]:
    out = {}
    for m in re.finditer(r"typedef struct (\w+) \{(.*?)\} \1;", _header_text(path), flags=re.S):
        fields = [_split_decl(f) for f in m.group(2).split(";") if f.strip()]
        out[m.group(1)] = fields
    return out


def header_enums(path=HEADER) -> Dict[str, Dict[str, int]]:
    out = {}
    for m in re.finditer(r"enum (\w+)\b[^{;]*\{(.*?)\};", _header_text(path), flags=re.S):
        out[m.group(1)] = {k: int(v) for k, v in re.findall(r"(\w+)\s*=\s*(\d+)", m.group(2))}
    return out


def header_defines(path=HEADER) -> Dict[str, int]:
    return {k: int(v) for k, v in re.findall(r"#define (DMAT_\w+) (\d+)", _header_text(path))}


def test_header_parses_into_something():
    fns, structs, enums = header_functions(), header_structs(), header_enums()
    assert len(fns) >= 14, sorted(fns)
    assert "dmat_check" in fns and len(fns["dmat_check"][1]) == 19
    assert set(structs) >= {"DmatInfo", "DmatAttackOptions", "DmatCheckResult"}
    assert set(enums) == {"DmatStatus", "DmatAgent", "DmatAttack", "DmatBackend", "DmatStart",
                          "DmatFlaReading"}


def test_every_header_function_is_declared():
    assert sorted(header_functions()) == sorted(_ffi.FUNCTIONS) == sorted(_ffi.PARAM_NAMES)


@pytest.mark.parametrize("name", sorted(header_functions()))
def test_function_signature_matches_header(name):
    ret, params = header_functions()[name]
    restype, argtypes = _ffi.FUNCTIONS[name]
    assert restype is c_to_ctypes(ret), f"{name} returns {ret}"
    assert len(argtypes) == len(params), f"{name}: arity {len(argtypes)} != {len(params)}"
    for i, ((ctype, pname), declared) in enumerate(zip(params, argtypes)):
        assert declared is c_to_ctypes(ctype), f"{name} parameter {i} {ctype} {pname}"
    assert tuple(p for _, p in params) == _ffi.PARAM_NAMES[name], f"{name}: parameter names"


def test_every_header_struct_is_declared():
    assert sorted(header_structs()) == sorted(_ffi.STRUCTS)


@pytest.mark.parametrize("name", sorted(header_structs()))
def test_struct_fields_match_header(name):
    fields = header_structs()[name]
    declared = _ffi.STRUCTS[name]._fields_
    assert [f for _, f in fields] == [f for f, _ in declared]
    for (ctype, fname), (_, t) in zip(fields, declared):
        assert t is c_to_ctypes(ctype), f"{name}.{fname} is {ctype}"


def test_enum_constants_match_header():
    enums = header_enums()
    flat = {k: v for values in enums.values() for k, v in values.items()}
    assert flat == _ffi.CONSTANTS
    assert {m.name: int(m) for m in dmat.Agent} == {
        k.removeprefix("DMAT_AGENT_"): v for k, v in enums["DmatAgent"].items()}
    assert {m.name: int(m) for m in dmat.Attack} == {
        k.removeprefix("DMAT_ATTACK_"): v for k, v in enums["DmatAttack"].items()}
    assert {m.name: int(m) for m in dmat.Start} == {
        k.removeprefix("DMAT_START_"): v for k, v in enums["DmatStart"].items()}
    assert {m.name: int(m) for m in dmat.Backend} == {
        k.removeprefix("DMAT_BACKEND_"): v for k, v in enums["DmatBackend"].items()}
    codes = {v for k, v in enums["DmatStatus"].items() if k != "DMAT_STATUS_OK"}
    assert codes == set(dmat.errors.STATUS_ERRORS)


def test_versions_match_header(lib):
    d = header_defines()
    assert d["DMAT_ABI_VERSION"] == _ffi.ABI_VERSION == lib.dmat_abi_version()
    want = f"{d['DMAT_VERSION_MAJOR']}.{d['DMAT_VERSION_MINOR']}.{d['DMAT_VERSION_PATCH']}"
    assert dmat.library_version() == want == dmat.__version__


def test_loaded_library_has_the_declarations(lib):
    for name, (restype, argtypes) in _ffi.FUNCTIONS.items():
        fn = getattr(lib, name)
        assert fn.restype is restype and fn.argtypes == list(argtypes), name


def test_status_names_come_from_the_library(lib):
    for name, code in _ffi.CONSTANTS.items():
        if name.startswith("DMAT_STATUS_"):
            assert lib.dmat_status_name(code).decode() == name

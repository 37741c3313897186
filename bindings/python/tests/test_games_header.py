"""The ctypes declarations of dmat._games_ffi against include/dmat_games.h:
every function (name, return type, each parameter's type and name in
order), every struct field (name, type, order), every enum constant and
the ABI version; and the loaded library answers with the same."""

from __future__ import annotations

import ctypes
import re

import pytest

from dmat import _games_ffi as _ffi
from dmat import games

from conftest import REPO
from test_header import c_to_ctypes as header_c_to_ctypes
from test_header import header_defines, header_enums, header_functions

HEADER = REPO / "include" / "dmat_games.h"

_SCALARS = {
    "uint8_t": ctypes.c_uint8,
    "int32_t": ctypes.c_int32,
    "uint32_t": ctypes.c_uint32,
    "uint64_t": ctypes.c_uint64,
    "size_t": ctypes.c_size_t,
    "float": ctypes.c_float,
    "double": ctypes.c_double,
    "DmatGamesStatus": ctypes.c_uint32,
    "DmatGamesStarts": ctypes.c_uint32,
}


def c_to_ctypes(decl: str):
    return header_c_to_ctypes(decl, _SCALARS, {"DmatGames": _ffi.DmatGames, **_ffi.STRUCTS})


def header_structs():
    text = re.sub(r"/\*.*?\*/", "", HEADER.read_text(), flags=re.S)
    out = {}
    for m in re.finditer(r"typedef struct (\w+) \{(.*?)\} \1;", text, flags=re.S):
        fields = []
        for f in (f.strip() for f in m.group(2).split(";")):
            if not f:
                continue
            fm = re.match(r"^(.*?)(\w+)(?:\[(\d+)\])?\s*$", f, flags=re.S)
            assert fm, f
            fields.append((fm.group(1).strip(), fm.group(2), fm.group(3)))
        out[m.group(1)] = fields
    return out


def test_the_header_parses_into_something():
    assert len(header_functions(HEADER)) == 11
    assert set(header_structs()) == {"DmatGamesOptions", "DmatGamesInfo", "DmatGamesStep"}
    assert set(header_enums(HEADER)) == {"DmatGamesStatus", "DmatGamesStarts"}


def test_every_function_is_declared_with_the_headers_signature():
    fns = header_functions(HEADER)
    assert sorted(fns) == sorted(_ffi.FUNCTIONS) == sorted(_ffi.PARAM_NAMES)
    for name, (ret, params) in fns.items():
        restype, argtypes = _ffi.FUNCTIONS[name]
        assert restype is c_to_ctypes(ret), f"{name} returns {ret}"
        assert [c_to_ctypes(c) for c, _ in params] == list(argtypes), name
        assert tuple(p for _, p in params) == _ffi.PARAM_NAMES[name], name


def test_every_struct_field_matches():
    structs = header_structs()
    assert sorted(structs) == sorted(_ffi.STRUCTS)
    for name, fields in structs.items():
        declared = _ffi.STRUCTS[name]._fields_
        assert [f for _, f, _ in fields] == [f for f, _ in declared], name
        for (ctype, fname, n), (_, t) in zip(fields, declared):
            want = c_to_ctypes(ctype)
            if n is not None:
                want = want * int(n)
                assert t._type_ is want._type_ and t._length_ == want._length_, f"{name}.{fname}"
            else:
                assert t is want, f"{name}.{fname} is {ctype}"


def test_constants_and_versions_match(games_lib):
    enums = header_enums(HEADER)
    assert {k: v for e in enums.values() for k, v in e.items()} == _ffi.CONSTANTS
    assert {m.name: int(m) for m in games.Starts} == {
        k.removeprefix("DMAT_GAMES_STARTS_"): v for k, v in enums["DmatGamesStarts"].items()}
    codes = {v for k, v in enums["DmatGamesStatus"].items() if v != 0}
    assert codes == set(games.STATUS_ERRORS)
    d = header_defines(HEADER)
    assert d["DMAT_GAMES_ABI_VERSION"] == _ffi.ABI_VERSION == games_lib.dmat_games_abi_version()
    assert d["DMAT_GAMES_SHAPING_PARTS"] == _ffi.SHAPING_PARTS == len(games.SHAPING_PARTS)
    for name, code in _ffi.CONSTANTS.items():
        if name.startswith("DMAT_GAMES_STATUS_"):
            assert games_lib.dmat_games_status_name(code).decode() == name
    opts = games_lib.dmat_games_default_options()
    assert (opts.starts, opts.threads, opts.max_steps) == (0, 0, 0)


@pytest.mark.parametrize("name", sorted(_ffi.FUNCTIONS))
def test_the_loaded_library_has_the_declarations(name, games_lib):
    restype, argtypes = _ffi.FUNCTIONS[name]
    fn = getattr(games_lib, name)
    assert fn.restype is restype and fn.argtypes == list(argtypes)

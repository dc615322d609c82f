"""The three EDS files that imitate typical commercial CiA 402 drives load with the python
`canopen` library's own parser and have the objects, data types, access types and PDO
mappability CiA 402 gives them."""
from __future__ import annotations

from dataclasses import dataclass
from importlib.resources import files

import canopen
import pytest
from canopen.objectdictionary import datatypes as dt

EDS_DIR = files("servo_rt.data") / "eds"

# CiA 402 object: (data type, access types allowed, PDO-mappable)
CIA402 = {
    0x6040: (dt.UNSIGNED16, {"rw"}, True),
    0x6041: (dt.UNSIGNED16, {"ro"}, True),
    0x6060: (dt.INTEGER8, {"rw"}, True),
    0x6061: (dt.INTEGER8, {"ro"}, True),
    0x6064: (dt.INTEGER32, {"ro"}, True),
    0x606C: (dt.INTEGER32, {"ro"}, True),
    0x6071: (dt.INTEGER16, {"rw"}, True),
    0x6077: (dt.INTEGER16, {"ro"}, True),
    0x607A: (dt.INTEGER32, {"rw"}, True),
    0x60B1: (dt.INTEGER32, {"rw"}, True),
    0x60B2: (dt.INTEGER16, {"rw"}, True),
    0x60FF: (dt.INTEGER32, {"rw"}, True),
    0x6502: (dt.UNSIGNED32, {"ro", "const"}, False),
}
# 0x6502 bit per mode of operation (CiA 402 table)
MODE_BIT = {"pp": 0, "pv": 2, "hm": 5, "ip": 6, "csp": 7, "csv": 8, "cst": 9}

@dataclass(frozen=True)
class Device:
    modes: set[str]
    n_rpdo: int
    n_tpdo: int
    has: set[int]
    lacks: set[int]


DEVICES = {
    "csp-csv-cst.eds": Device(
        {"pp", "pv", "hm", "csp", "csv", "cst"}, 2, 3,
        has={0x6071, 0x60B1, 0x60B2, 0x608F, 0x6091, 0x6092, 0x60C2, 0x60FF}, lacks={0x60C1}),
    "pp-pv-ip.eds": Device(
        {"pp", "pv", "hm", "ip"}, 2, 2,
        has={0x60C1, 0x60C2, 0x60FF, 0x608F, 0x6091}, lacks={0x6071, 0x60B1, 0x60B2}),
    "four-pdo-noscale.eds": Device(
        {"csp", "cst"}, 4, 4,
        has={0x6071, 0x60B2, 0x60C2}, lacks={0x608F, 0x6091, 0x6092, 0x60B1, 0x60FF}),
}


def _load(name: str, node_id: int = 5) -> canopen.ObjectDictionary:
    return canopen.import_od(str(EDS_DIR / name), node_id=node_id)


@pytest.mark.parametrize("name", sorted(DEVICES))
def test_device_has_what_it_claims(name: str) -> None:
    want = DEVICES[name]
    od = _load(name)
    assert od[0x1000].default & 0xFFFF == 402                      # device profile 402
    modes = od[0x6502].default
    assert {m for m, bit in MODE_BIT.items() if modes >> bit & 1} == want.modes
    assert all(i in od for i in want.has), [hex(i) for i in want.has if i not in od]
    assert not any(i in od for i in want.lacks)
    for index, (dtype, access, mappable) in CIA402.items():
        if index not in od:
            continue
        var = od[index]
        assert (var.data_type, var.access_type in access, var.pdo_mappable) == (dtype, True, mappable), hex(index)
    info = od.device_information
    assert (info.nr_of_RXPDO, info.nr_of_TXPDO) == (want.n_rpdo, want.n_tpdo)
    for kind, comm, mapping, count in (("R", 0x1400, 0x1600, want.n_rpdo),
                                       ("T", 0x1800, 0x1A00, want.n_tpdo)):
        assert all(comm + n in od and mapping + n in od for n in range(count)), kind
        assert comm + count not in od and mapping + count not in od, kind
        for n in range(count):
            # the default COB-IDs are the predefined connection set, relative to the node-ID
            base = (0x200 if kind == "R" else 0x180) + 0x100 * n
            assert od[comm + n][1].default == base + 5
            assert od[mapping + n][0].data_type == dt.UNSIGNED8
            assert all(od[mapping + n][s].data_type == dt.UNSIGNED32 for s in range(1, 9))


@pytest.mark.parametrize("name", sorted(DEVICES))
def test_default_pdo_mappings_name_mappable_objects_within_64_bits(name: str) -> None:
    od = _load(name)
    for mapping in [*range(0x1600, 0x1604), *range(0x1A00, 0x1A04)]:
        if mapping not in od:
            continue
        entries = [od[mapping][s].default for s in range(1, od[mapping][0].default + 1)]
        assert sum(e & 0xFF for e in entries) <= 64
        for e in entries:
            var = od.get_variable(e >> 16, (e >> 8) & 0xFF)
            assert var is not None, hex(e)
            assert var.pdo_mappable and len(var) == e & 0xFF, hex(e)
            assert ("w" in var.access_type) == (mapping < 0x1A00), hex(e)


def test_interpolation_objects_have_cia402_types() -> None:
    od = _load("pp-pv-ip.eds")
    assert (od[0x60C1][1].data_type, od[0x60C1][1].pdo_mappable) == (dt.INTEGER32, True)
    assert (od[0x60C2][1].data_type, od[0x60C2][2].data_type) == (dt.UNSIGNED8, dt.INTEGER8)

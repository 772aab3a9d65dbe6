"""Degenerate poses: exactly perpendicular / parallel / antiparallel axes, coaxial bodies,
disk faces parallel and overlapping, b's disk in a's disk plane, touching, and tiny to huge
gaps; plus input validation (errors name the field)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from daemon.geometry import Cylinder, separation, separation_batch
from tests.depth import every, examples
from tests.geometry.ref_checks import TOL_REL, check_separation, cylinder
from tests.geometry.ref_poses import DEGENERATE_FAMILIES, Pose, degenerate_pair
from tests.geometry.ref_strategies import CI, FINITENESS, FINITENESS_VALUES, SEEDS

Z = np.array([0.0, 0.0, 1.0])
INF = math.inf


@settings(CI, max_examples=examples(300))  # 8 families x 4 finiteness x (aligned or rotated axes)
@given(SEEDS, FINITENESS, st.sampled_from(DEGENERATE_FAMILIES))
@every(  # each family with each finiteness (the seed decides aligned or rotated axes)
    seed=list(range(32)), fin=FINITENESS_VALUES * 8, family=[f for f in DEGENERATE_FAMILIES for _ in range(4)]
)
def test_degenerate_families_match_the_reference(seed: int, fin: tuple[bool, bool], family: str) -> None:
    a, b = degenerate_pair(np.random.default_rng(seed), family, *fin)
    check_separation(a, b, separation(cylinder(a), cylinder(b)))


def _p(base, axis, length, diameter) -> Pose:  # noqa: ANN001
    return Pose(np.asarray(base, float), np.asarray(axis, float), float(length), float(diameter))


HAND_BUILT = {
    # name: (a, b, expected distance, expected penetration) in mm-free units (D = 1)
    "coaxial facing disks, gap 0.25": (_p((0, 0, 0), Z, INF, 1), _p((0, 0, -0.25), -Z, INF, 1), 0.25, 0.0),
    "coaxial facing disks, touching": (_p((0, 0, 0), Z, INF, 1), _p((0, 0, 0), -Z, INF, 1), 0.0, 0.0),
    "coaxial, b's disk inside a": (_p((0, 0, 0), Z, INF, 1), _p((0, 0, 0.3), -Z, INF, 1), 0.0, 0.3),
    "parallel side by side, gap 0.5": (_p((0, 0, 0), Z, INF, 1), _p((1.5, 0, 0), Z, INF, 1), 0.5, 0.0),
    "parallel, overlapping by 0.1 sideways": (_p((0, 0, 0), Z, INF, 1), _p((0.9, 0, 0), Z, INF, 1), 0.0, 0.1),
    "coaxial same direction": (_p((0, 0, 0), Z, INF, 1), _p((0, 0, -0.5), Z, INF, 1), 0.0, 1.0),
    "antiparallel side by side, gap 1e-9": (
        _p((0, 0, 0), Z, INF, 1), _p((1 + 1e-9, 0, 3), -Z, INF, 1), 1e-9, 0.0),
    "b's disk in a's disk plane, beside a": (_p((0, 0, 0), Z, INF, 1), _p((2.0, 0, 0), -Z, INF, 1), 1.0, 0.0),
    "b's disk in a's disk plane, faces touching": (
        _p((0, 0, 0), Z, INF, 1), _p((0.5, 0, 0), -Z, INF, 1), 0.0, 0.0),
    "perpendicular, b's shell on a's disk": (
        _p((0, 0, 0), -Z, INF, 1), _p((-2, 0, 0.5), (1, 0, 0), INF, 1), 0.0, 0.0),
    "perpendicular, b's shell 1e-9 above a's disk": (
        _p((0, 0, 0), -Z, INF, 1), _p((-2, 0, 0.5 + 1e-9), (1, 0, 0), INF, 1), 1e-9, 0.0),
    "perpendicular crossing shells, gap 1e4 D": (
        _p((0, 0, -5), Z, 10, 1), _p((1e4 + 1, -5, 0), (0, 1, 0), 10, 1), 1e4, 0.0),
    "finite coaxial end to end, gap 1e-6": (_p((0, 0, 0), Z, 2, 1), _p((0, 0, 2 + 1e-6), Z, 3, 1), 1e-6, 0.0),
    "thin disk threaded on a long rod": (_p((0, 0, -5), Z, 10, 1), _p((0, 0, 0), Z, 0.01, 2), 0.0, 1.5),
}


@pytest.mark.parametrize("name", sorted(HAND_BUILT))
def test_hand_built_degenerate_poses(name: str) -> None:
    a, b, distance, penetration = HAND_BUILT[name]
    sep = separation(cylinder(a), cylinder(b))
    tol = TOL_REL * max(a.diameter, b.diameter)
    assert abs(sep.distance - distance) <= tol, (name, sep)
    assert abs(sep.penetration - penetration) <= tol, (name, sep)
    check_separation(a, b, sep)


GOOD = {"base": (0.0, 0.0, 0.0), "axis": (0.0, 0.0, 1.0), "length": 1.0, "diameter": 1.0}
BAD_VALUES = {
    "base": [(math.nan, 0, 0), (0, math.inf, 0), (0, 0)],
    "axis": [(0, 0, 0), (math.nan, 0, 1), (0, -math.inf, 1)],
    "length": [0.0, -1.0, math.nan],
    "diameter": [0.0, -1.0, math.nan, math.inf],
}


@pytest.mark.parametrize(
    "field,value", [(f, v) for f, values in BAD_VALUES.items() for v in values], ids=lambda x: repr(x)
)
def test_cylinder_rejects_bad_input_naming_the_field(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=field):
        Cylinder(**{**GOOD, field: value})


@pytest.mark.parametrize(
    "field,value", [(f, v) for f, values in BAD_VALUES.items() for v in values if f != "base" or len(v) == 3],
    ids=lambda x: repr(x),
)
@pytest.mark.parametrize("side", ["a", "b"])
def test_batch_rejects_bad_input_naming_the_field(field: str, value: object, side: str) -> None:
    args = {}
    for s in ("a", "b"):
        for f, v in GOOD.items():
            args[f"{f}_{s}"] = np.array([v, v]) if f in ("length", "diameter") else np.array([v, v], float)
    bad = np.array(args[f"{field}_{side}"], dtype=float)
    bad[1] = value
    args[f"{field}_{side}"] = bad
    with pytest.raises(ValueError, match=f"{field}_{side}"):
        separation_batch(**args)


# Poses of the geometry findings (docs/explanation/geometry-findings.md; their claims are checked
# in test_findings.py), full precision (metres), kept as regression tests.
FINDING_POSES = {
    "F2 skew semi-infinite overlap (a)": (
        _p([0.00159411341232852, -0.002813579023692567, -0.0019024032830364018],
           [0.20830963592051863, 0.4231229185643666, 0.8818016167870376], INF, 0.0009568419286554103),
        _p([0.0009314262927507228, -0.003051242854853897, -0.0015072188600764773],
           [-0.3316730989163332, 0.9008130492786338, 0.2802299157915973], INF, 0.0010557895988252653)),
    "F2 skew semi-infinite overlap (b)": (
        _p([-0.0029316173448963785, -0.0014470900445062386, -0.0020717078613767866],
           [-0.9689011376206981, 0.08580453581443581, -0.2320951683059909], 0.00177290034379436,
           0.0012271266535710916),
        _p([-0.003241857954180562, -0.0014536369169976116, -0.0014933905189230268],
           [0.29648369127615354, 0.9471287498537263, 0.12265623509542425], INF, 0.0006359527718364759)),
    "F3 antiparallel caps 1e-12 apart": (
        _p([0.0027150134082882466, -0.0017189693080806325, -0.0020079657923992413],
           [0.0832928940693982, 0.9541698972106322, -0.2874406043943616], INF, 0.0008880842305628781),
        _p([0.001993117431242574, -0.0015894799598275302, -0.0017873079138751426],
           [-0.0832928940693982, -0.9541698972106322, 0.2874406043943616], INF, 0.0011751499256736704)),
    "F3 touching rim on disk": (
        _p([0.0028378542717356447, 0.0025239845598943934, 0.0019237960022470038],
           [-0.5693801451954205, -0.1734796148489271, 0.8035614932841852], 0.003927278946091556,
           0.0008512604461932403),
        _p([0.0024281299547743345, 0.001834102471459793, 0.0014845397996734655],
           [-0.8076365547470923, 0.5716910980801003, -0.14454232533142644], INF, 0.0009782283603881204)),
    "F4 touching rim-rim": (
        _p([-0.0013812797174167781, -0.002754158856382832, -0.0029008341868288256],
           [-0.36806344459523743, 0.24845534974903277, 0.8959906472356587], INF, 0.0011369616873214542),
        _p([-0.0007733856719901836, -0.0032219118884570723, -0.0027118281484074572],
           [-0.2588911056838698, 0.017165677610344075, -0.965753972246535], INF, 0.0005335855753054643)),
    "F6 antiparallel semi-infinite, 1e-12 apart": (
        _p([-0.0006699312536164559, 0.00010089262476829664, 0.0005945544467816086],
           [-0.7519760675381024, 0.5937983710720555, -0.28624375689629383], INF, 0.0012928613179109148),
        _p([-0.0012469309448932594, -0.0007577535581060055, 0.0003291416890511625],
           [0.7519760675381024, -0.5937983710720555, 0.28624375689629383], INF, 0.0011970536504968693)),
    "F6 antiparallel semi-infinite, 0.22 mm apart": (
        _p([-0.0017649112588808257, -0.0017991936422154563, -3.294243171418066e-05],
           [0.31360064423863165, 0.9423713564457284, 0.1165798545365064], INF, 0.0010407036736836239),
        _p([-0.0015135597783507634, -0.0017301678604969243, -0.0012670484987047565],
           [-0.31360064423863165, -0.9423713564457284, -0.1165798545365064], INF, 0.0010471268050439631)),
    "F7 coaxial semi-infinite, same direction": (
        _p([0.0027601385497882545, 0.0007397551327224816, 0.00073342253893337],
           [0.9946593677976583, -0.0978538974021053, -0.03282311404454168], INF, 0.0013782405115302994),
        _p([0.0020164033481312104, 0.0008129232850301643, 0.000757965318233766],
           [0.9946593677976583, -0.0978538974021053, -0.03282311404454168], INF, 0.0009395691585797099)),
    "F8 near-parallel (3.7e-7 rad) semi-infinite overlap": (
        _p([0.0004044431003673246, -0.0009551403614838878, 0.0003320045880817031],
           [-0.1848854749341045, 0.7071397489012495, 0.6824739824215048], INF, 0.001495582384125552),
        _p([-0.0013022610837438585, -0.0008191185809041909, -0.0011860183705410508],
           [-0.18488512038367594, 0.7071397483434656, 0.6824740790487606], INF, 0.0007564723044996439)),
    "F8 near-parallel (2.3e-7 rad) semi-infinite overlap": (
        _p([-0.00048301037487768773, -0.0007154624744808465, 0.00030363426336789455],
           [-0.3875805807576555, 0.8437155284675913, 0.37138309121742674], INF, 0.0007060344387586183),
        _p([-0.002446819281609585, -0.0017035582624922484, 0.0005577172794438117],
           [-0.38758040201767946, 0.843715645763257, 0.371383011278255], INF, 0.0011681425662306104)),
    "F9 parallel finite, faces touching": (
        _p([0.0004184895794272494, -0.0029110689789755345, 0.00299310574512287],
           [0.08486458565400358, -0.007196691592260835, -0.9963665037183357], 0.007769160120661529,
           0.001377374162199915),
        _p([0.00023091416364040733, -0.003370293713448761, -0.004817046144543081],
           [0.08486458565400358, -0.007196691592260835, -0.9963665037183357], 0.0019725744368174767,
           0.0005037908518642525)),
    "F10 near-parallel semi-infinite, closest points 1.1e5 m out": (
        _p([0.0009425824123501628, 0.0007915879495627915, 4.728217419671488e-05],
           [-0.28438259075281297, -0.933381820708328, 0.2189176074415325], INF, 0.000907234154652448),
        _p([-0.0010359305144956943, 0.0005712905367907048, -0.0019373255497725094],
           [-0.28438259414901995, -0.9333818171158111, 0.2189176183468576], INF, 0.0005982641138281328)),
}


@pytest.mark.parametrize("name", list(FINDING_POSES))
def test_finding_poses(name: str) -> None:
    a, b = FINDING_POSES[name]
    check_separation(a, b, separation(cylinder(a), cylinder(b)))

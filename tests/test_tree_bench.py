"""ciddp.controller.tree_bench's conversions, which its comparison of adam-robotics rests on: the URDF written from the
plain data and the map of adam's floating base onto the tree's coordinates reproduce MuJoCo on the 3-D
hopper and the skew model (off-origin anchors, two joints in a body, a welded body). Skipped without adam."""

from __future__ import annotations

from pathlib import Path

import casadi as ca
import pytest

from ciddp.controller import tree_bench
from ciddp.controller.mjcf_tree import read_tree

pytest.importorskip("adam")
REPO = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("path", [REPO / "mjcf" / "hopper3d.xml", REPO / "tests" / "mjcf" / "skew.xml"],
                         ids=lambda p: p.stem)
def test_adam_on_the_urdf_of_the_plain_data_is_mujocos_model(path):
    tree_bench.patch_adam_prismatic()
    tree = read_tree(path)
    system = tree_bench.adam_system(tree, tree_bench.adam_from_urdf(tree))
    fns = {"M": ca.Function("M", [system.q], [system.M]), "c": ca.Function("c", [system.q, system.qd], [system.c])}
    errors = tree_bench.errors_against_mujoco(path, fns, states=20)
    assert max(errors.values()) < 1e-9, errors


def test_the_table_names_a_variant_that_cannot_be_built():
    rows = [{"model": "m", "nq": 2, "variant": "v", "note": "ValueError: no"},
            {"model": "m", "nq": 2, "variant": "w", "err_M": 1e-16, "err_c": 2e-16, "n_M": 10, "n_c": 20,
             "n_step": 30, "n_G": 40, "ns_M": 1.0, "ns_c": 2.0, "ns_step": 3.0, "ns_G": 4.0}]
    lines = tree_bench.table(rows).splitlines()
    assert lines[2] == "| m (2) | v | ValueError: no |||||||||"
    assert lines[3] == "| m (2) | w | 1.0e-16 | 2.0e-16 | 10 | 20 | 30 | 40 | 1 | 2 | 3 | 4 |"

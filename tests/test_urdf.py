"""`compile --urdf`: the arm's link side as URDF, and (when the optional `pin` package is
installed) pinocchio's mass matrix, Coriolis and gravity terms on that URDF equal the
link-side block of testbed's model."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from testbed.compiler import compile_text
from testbed.errors import RequestError
from testbed.report.urdf import link_inertials, to_urdf

ARM3 = """
joint shoulder: M-S-B-C-L
joint elbow: M-S-B-C-L on shoulder
joint wrist: M-S-L on elbow
wrist.L: Link(a = rigid, L = 0.004 kg*m^2, L_m = 0.3 kg, L_cm = 0.1 m, length = 0.2 m)
elbow.M: Motor(mass = 0.5 kg, offset = 0.03 m)
option payload = 0.2 kg
"""
_models: dict = {}


def model_of(text):
    if text not in _models:
        _models[text] = compile_text(text, "arm3.tb")
    return _models[text]


def link_block(model):
    """Indices (in the dynamic coordinates and in x) of every joint's link angle."""
    dyn = model.options["dynamic_coordinates"]
    links = [j["link"] for j in model.options["arm"]["joints"]]
    return [dyn.index(q) for q in links], [model.state_names.index(q) for q in links], \
        [model.state_names.index(q + "_dot") for q in links]


def test_urdf_is_well_formed_and_carries_the_lumped_masses():
    model = model_of(ARM3)
    root = ET.fromstring(to_urdf(model))
    assert [j.get("name") for j in root.iter("joint")] == ["shoulder", "elbow", "wrist"]
    masses = [float(link.find("inertial/mass").get("value")) for link in root.iter("link") if link.find("inertial")
              is not None]
    P = dict(zip(model.param_names, model.p0()))
    modules = lambda j: sum(P[n] for n in P if n.startswith(j + ".") and n.endswith(".mass"))  # noqa: E731
    expected = [P["shoulder.L.L_m"] + modules("elbow"), P["elbow.L.L_m"] + modules("wrist"),
                P["wrist.L.L_m"] + P["arm.payload"]]
    np.testing.assert_allclose(masses, expected, rtol=1e-14)
    # total mass times CoM height equals what the gravity term sees at a horizontal arm
    assert sum(masses) == pytest.approx(sum(li["mass"] for li in link_inertials(model)))
    with pytest.raises(RequestError, match="single joint"):
        to_urdf(compile_text("M-S-B-C-L"))


@pytest.mark.parametrize("text", [ARM3, ARM3 + "option kinetic = spong\n"])
def test_pinocchio_equals_the_link_side_dynamics(text, tmp_path):
    pin = pytest.importorskip("pinocchio")
    model = model_of(text)
    rng = np.random.default_rng(21)
    dyn_idx, q_idx, v_idx = link_block(model)
    for _ in range(3):
        pv = model.p0()
        for i, name in enumerate(model.param_names):  # random, physical parameters
            if name.endswith((".mass", ".length", ".L_m", ".L_cm", ".M", ".S_i", ".S_o", ".B", ".C_i")) \
                    or name == "arm.payload":
                pv[i] *= rng.uniform(0.5, 1.5)
        for i, name in enumerate(model.param_names):
            if name.endswith(".L_m"):
                link = name[:-4]
                pv[model.param_index(link + ".L")] = pv[i] * pv[model.param_index(link + ".L_cm")] ** 2 \
                    + rng.uniform(0.001, 0.02)
        path = tmp_path / "arm.urdf"
        path.write_text(to_urdf(model, pv))
        robot = pin.buildModelFromUrdf(str(path))
        robot.gravity.linear = np.array([0.0, 0.0, -pv[model.param_index("model.g")]])
        data = robot.createData()
        x = rng.normal(size=model.nx)
        q, v = x[q_idx], x[v_idx]
        M = np.array(model.functions["mass_matrix"](x, pv))[np.ix_(dyn_idx, dyn_idx)]
        c = np.array(model.functions["coriolis"](x, pv)).ravel()[dyn_idx]
        g = np.array(model.functions["gravity"](x, pv)).ravel()[dyn_idx]
        np.testing.assert_allclose(pin.crba(robot, data, q), M, rtol=1e-10, atol=1e-12)
        g_pin = pin.computeGeneralizedGravity(robot, data, q)
        np.testing.assert_allclose(g_pin, g, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(pin.nonLinearEffects(robot, data, q, v) - g_pin, c, rtol=1e-10, atol=1e-10)


def test_urdf_of_a_single_joint_is_refused_before_its_description(capsys):
    """It had printed the whole model description, then the error."""
    from conftest import CONFIGS
    from testbed.cli import main

    assert main(["compile", str(CONFIGS / "bsa.tb"), "--urdf", "never.urdf"]) == 2
    out = capsys.readouterr()
    assert out.out == "" and "single joint, not an arm; --urdf needs `joint` lines" in out.err

"""Tests of aeb.params: every block refuses impossible values with a ValueError naming field and range."""

from __future__ import annotations

import dataclasses
import re

import pytest

from aeb.params import (
    ActuatorParams,
    EgoConfig,
    LQRParams,
    ModelParams,
    PIDParams,
    SMCParams,
    SupervisorParams,
    TyreParams,
    VehicleParams,
)

NAN = float("nan")
INF = float("inf")

# (class, field, bad value, text the allowed range must show)
OUT_OF_RANGE = [
    (VehicleParams, "mass_kg", 0.0, "0.0 < VehicleParams.mass_kg"),
    (VehicleParams, "mass_kg", -1420.0, "0.0 < VehicleParams.mass_kg"),
    (VehicleParams, "g_mps2", 0.0, "0.0 < VehicleParams.g_mps2"),
    (VehicleParams, "lf_m", -0.1, "0.0 < VehicleParams.lf_m"),
    (VehicleParams, "lr_m", 0.0, "0.0 < VehicleParams.lr_m"),
    (VehicleParams, "h_m", -0.55, "0.0 <= VehicleParams.h_m"),
    (VehicleParams, "wheel_radius_m", 0.0, "0.0 < VehicleParams.wheel_radius_m"),
    (VehicleParams, "wheel_inertia_kgm2", -0.6, "0.0 < VehicleParams.wheel_inertia_kgm2"),
    (VehicleParams, "wheel_inertia_kgm2", 0.0, "0.0 < VehicleParams.wheel_inertia_kgm2"),
    (VehicleParams, "yaw_inertia_kgm2", -1.0, "0.0 <= VehicleParams.yaw_inertia_kgm2"),
    (VehicleParams, "length_m", 0.0, "0.0 < VehicleParams.length_m"),
    (TyreParams, "B", 0.0, "0.0 < TyreParams.B"),
    (TyreParams, "B", -24.0, "0.0 < TyreParams.B"),
    (TyreParams, "D", 0.0, "0.0 < TyreParams.D"),
    (TyreParams, "D", -0.9, "0.0 < TyreParams.D"),
    (TyreParams, "D", 2.5, "TyreParams.D <= 2.0"),
    (TyreParams, "C", 1.0, "1.0 < TyreParams.C < 2.0"),
    (TyreParams, "C", 2.0, "1.0 < TyreParams.C < 2.0"),
    (TyreParams, "C", 0.5, "1.0 < TyreParams.C < 2.0"),
    (ActuatorParams, "max_brake_torque_Nm", 0.0, "0.0 < ActuatorParams.max_brake_torque_Nm"),
    (ActuatorParams, "max_drive_torque_Nm", -1.0, "0.0 <= ActuatorParams.max_drive_torque_Nm"),
    (SupervisorParams, "margin_m", -0.1, "0.0 <= SupervisorParams.margin_m"),
    (SupervisorParams, "min_speed_mps", -4.0, "0.0 <= SupervisorParams.min_speed_mps"),
    (SupervisorParams, "stop_decel_fraction", 0.0, "0.0 < SupervisorParams.stop_decel_fraction <= 1.0"),
    (SupervisorParams, "stop_decel_fraction", 1.5, "0.0 < SupervisorParams.stop_decel_fraction <= 1.0"),
    (PIDParams, "kp", -1.0, "0.0 <= PIDParams.kp"),
    (PIDParams, "ki", -1.0, "0.0 <= PIDParams.ki"),
    (PIDParams, "kd", -1.0, "0.0 <= PIDParams.kd"),
    (PIDParams, "filter_N", 0.0, "0.0 < PIDParams.filter_N"),
    (SMCParams, "eta", 0.0, "0.0 < SMCParams.eta"),
    (SMCParams, "a", -1.0, "0.0 < SMCParams.a"),
    (LQRParams, "q_slip", 0.0, "0.0 < LQRParams.q_slip"),
    (LQRParams, "r_torque", 0.0, "0.0 < LQRParams.r_torque"),
    (LQRParams, "q_speed", -1e-2, "0.0 <= LQRParams.q_speed"),
    (LQRParams, "q_omega", -1.0, "0.0 <= LQRParams.q_omega"),
    (LQRParams, "max_design_slip_fraction", 1.0, "0.0 < LQRParams.max_design_slip_fraction < 1.0"),
    (LQRParams, "max_design_slip_fraction", 0.0, "0.0 < LQRParams.max_design_slip_fraction < 1.0"),
    (ModelParams, "slip_speed_floor_mps", 0.0, "0.0 < ModelParams.slip_speed_floor_mps"),
    (ModelParams, "rest_speed_mps", -1e-3, "0.0 < ModelParams.rest_speed_mps"),
    (EgoConfig, "step_s", 0.0, "0.0 < EgoConfig.step_s <= 0.1"),
    (EgoConfig, "step_s", -1e-3, "0.0 < EgoConfig.step_s <= 0.1"),
    (EgoConfig, "step_s", 0.5, "0.0 < EgoConfig.step_s <= 0.1"),
]


@pytest.mark.parametrize(
    "cls, name, value, allowed", OUT_OF_RANGE, ids=[f"{c.__name__}.{n}={v}" for c, n, v, _ in OUT_OF_RANGE]
)
def test_out_of_range_value_names_field_and_allowed_range(cls, name, value, allowed) -> None:
    with pytest.raises(ValueError, match=re.escape(f"{cls.__name__}.{name} = {value!r} is out of range")) as exc:
        cls(**{name: value})
    assert f"allowed {allowed}" in str(exc.value)


NUMERIC_FIELDS = [
    (VehicleParams, "mass_kg"),
    (VehicleParams, "h_m"),
    (VehicleParams, "wheel_inertia_kgm2"),
    (TyreParams, "B"),
    (TyreParams, "C"),
    (TyreParams, "D"),
    (ActuatorParams, "max_brake_torque_Nm"),
    (SupervisorParams, "margin_m"),
    (SupervisorParams, "stop_decel_fraction"),
    (PIDParams, "kp"),
    (SMCParams, "eta"),
    (LQRParams, "q_speed"),
    (LQRParams, "r_torque"),
    (ModelParams, "slip_speed_floor_mps"),
    (EgoConfig, "step_s"),
]


@pytest.mark.parametrize("value", [NAN, INF, -INF])
@pytest.mark.parametrize("cls, name", NUMERIC_FIELDS, ids=[f"{c.__name__}.{n}" for c, n in NUMERIC_FIELDS])
def test_non_finite_value_is_rejected_by_name(cls, name, value) -> None:
    with pytest.raises(ValueError, match=re.escape(f"{cls.__name__}.{name} must be finite")):
        cls(**{name: value})


@pytest.mark.parametrize("value", ["heavy", None, [1.0], "1e3x"])
@pytest.mark.parametrize("cls, name", [(VehicleParams, "mass_kg"), (TyreParams, "D"), (EgoConfig, "step_s")])
def test_non_number_is_rejected_by_name(cls, name, value) -> None:
    with pytest.raises(ValueError, match=re.escape(f"{cls.__name__}.{name} must be a number")):
        cls(**{name: value})


@pytest.mark.parametrize("name", ["pid", "SMC", "", "lqr ", "mpc"])
def test_unknown_controller_is_rejected(name: str) -> None:
    with pytest.raises(ValueError, match=r"EgoConfig\.controller = .*allowed 'smc', 'lqr', 'ttc', 'none'"):
        EgoConfig(controller=name)


@pytest.mark.parametrize("name", ["smc", "lqr"])
def test_known_controllers_are_accepted(name: str) -> None:
    assert EgoConfig(controller=name).controller == name


@pytest.mark.parametrize(
    "field_name, value",
    [
        ("schedule_speeds_mps", (10.0,)),
        ("schedule_speeds_mps", (1.0, 5.0, 5.0)),
        ("schedule_speeds_mps", (10.0, 5.0)),
        ("schedule_speeds_mps", (0.0, 5.0, 10.0)),
        ("schedule_slip_fractions", (0.5,)),
        ("schedule_slip_fractions", (0.5, 0.25)),
        ("schedule_slip_fractions", (-0.1, 0.5)),
    ],
)
def test_bad_lqr_schedule_is_rejected(field_name: str, value) -> None:
    with pytest.raises(
        ValueError, match=rf"LQRParams\.{field_name} must hold at least two positive, strictly increasing"
    ):
        LQRParams(**{field_name: value})


def test_bad_controller_tyre_type_is_rejected() -> None:
    with pytest.raises(ValueError, match=r"EgoConfig\.controller_tyre must be TyreParams or None"):
        EgoConfig(controller_tyre=0.9)


def test_defaults_are_table_1() -> None:
    v, t = VehicleParams(), TyreParams()
    assert (v.mass_kg, v.h_m, v.lf_m, v.lr_m, v.wheel_radius_m, v.wheel_inertia_kgm2, v.g_mps2) == (
        1420.0,
        0.55,
        1.01,
        1.452,
        0.3,
        0.6,
        9.81,
    )
    assert v.yaw_inertia_kgm2 == 1027.8
    assert (t.B, t.C, t.D) == (24.0, 1.5, 0.9)
    assert v.wheelbase_m == pytest.approx(2.462)


def test_boundary_values_that_are_allowed() -> None:
    # closed ends of the ranges are accepted
    assert SupervisorParams(margin_m=0.0, min_speed_mps=0.0, stop_decel_fraction=1.0).margin_m == 0.0
    assert VehicleParams(h_m=0.0).h_m == 0.0
    assert TyreParams(D=2.0).D == 2.0
    assert EgoConfig(step_s=0.1).step_s == 0.1
    assert PIDParams(kp=0.0, ki=0.0, kd=0.0).kp == 0.0


def test_params_are_frozen_and_replace_revalidates() -> None:
    v = VehicleParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.mass_kg = 1.0  # type: ignore[misc]
    with pytest.raises(ValueError, match=r"VehicleParams\.mass_kg"):
        dataclasses.replace(v, mass_kg=-5.0)


def test_assumed_tyre_defaults_to_the_true_tyre() -> None:
    wet = TyreParams(D=0.5)
    assert EgoConfig().assumed_tyre == TyreParams()
    assert EgoConfig(tyre=wet).assumed_tyre is wet
    assert EgoConfig(controller_tyre=wet).assumed_tyre is wet

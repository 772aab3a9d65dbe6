"""Turning a validated :class:`~daemon.config_schema.RigConfig` into the loop's parts that do
not depend on whether the rig is real or simulated: the drivers' axis configurations, the
stage controllers (configured and activated, all or none), the rig axes with their limits,
and the loop's settings. The simulated rig (:mod:`daemon.cli.sim_rig_assembly`) and the hardware path of
``microrig run`` both use these."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import Protocol, TypeVar

import numpy as np

from daemon.config_schema import RigConfig, StageSettings
from daemon.control import ControlGains
from daemon.geometry import body_separations
from daemon.geometry.types import Body
from daemon.kinematics import RigKinematics, default_rig
from daemon.ports import FrameSource, PoseEstimator, Stage
from daemon.runtime.actuation import AxisBinding, RigAxes
from daemon.runtime.control_adapter import PaperControl
from daemon.runtime.loop import ControlLoop, LoopSettings, LoopSink
from daemon.runtime.occlusion import OcclusionBridge
from daemon.runtime.snapshot import CommandInbox
from drivers.errors import DeviceError
from drivers.registry import create_stage_controller
from drivers.stage import AxisConfig, StageController

_logger = logging.getLogger(__name__)


class RigStartError(RuntimeError):
    """One or more devices failed to start; the message lists every one of them."""


def axis_configs(config: RigConfig, stage: str) -> dict[str, AxisConfig]:
    """The drivers' :class:`AxisConfig` of every rig axis on controller ``stage`` (SI)."""
    out = {}
    for name in config.stages[stage].axes:
        a = config.axes[name]
        out[name] = AxisConfig(
            name=name,
            channel=a.channel,
            steps_per_unit=a.steps_per_unit,
            direction=a.direction,
            soft_min=a.soft_min,
            soft_max=a.soft_max,
            max_velocity=a.max_velocity,
            kind="rotary" if a.kind == "rotary" else "linear",
        )
    return out


def open_stages(
    config: RigConfig, port_for: Callable[[StageSettings], str] | None = None
) -> dict[str, StageController]:
    """Create, configure and activate every stage controller of ``config``.

    ``port_for`` maps a stage to the port to open (default: its configured port; the simulated
    rig passes its emulators' URLs). Every controller is tried, so one error lists every device
    that failed; on any failure the ones that started are closed again.

    Each controller's I/O worker asks for SCHED_FIFO just below the cameras' acquisition
    threads (loop priority - 6; none when the loop asks none): a worker starved by the host's
    other work sends servo moves and refreshes the state late. ``io_scheduling`` says what it got.
    """
    loop = config.loop.realtime_priority
    io_priority = None if loop is None or loop <= 1 else loop - 6 if loop > 6 else loop - 1

    def port(name: str) -> str:
        stage = config.stages[name]
        return stage.port if port_for is None else port_for(stage)

    def label(name: str) -> str:
        return f"stage {name} ({config.stages[name].driver} on {port(name)})"

    def create(name: str) -> StageController:
        stage = config.stages[name]
        controller = create_stage_controller(
            stage.driver, port(name), axis_configs(config, name), **stage.options
        )
        controller.io_priority = io_priority
        return controller

    return open_all(list(config.stages), create, label, close_stages, (KeyError,))


class Startable(Protocol):
    """A device :func:`open_all` starts: a :class:`drivers.lifecycle.LifecycleDevice`'s first
    two transitions."""

    def configure(self) -> None: ...

    def activate(self) -> None: ...


T = TypeVar("T", bound=Startable)


def open_all(
    names: list[str],
    create: Callable[[str], T],
    label: Callable[[str], str],
    close_all: Callable[[Mapping[str, T]], None],
    also_catch: tuple[type[BaseException], ...] = (),
) -> dict[str, T]:
    """Create, configure and activate one device per name, all or none: every device is tried,
    so one :class:`RigStartError` names each that failed (``label(name)``, then the cause); on
    any failure the ones that started are closed again."""
    started: dict[str, T] = {}
    failures: list[str] = []
    caught: tuple[type[BaseException], ...] = (
        DeviceError, OSError, ValueError, TypeError, ImportError, *also_catch
    )
    for name in names:
        try:
            device = create(name)
            device.configure()
            device.activate()
        except caught as err:
            failures.append(f"{label(name)}: {err}")
            continue
        started[name] = device
    if failures:
        close_all(started)
        raise RigStartError("; ".join(failures))
    return started


def close_stages(controllers: Mapping[str, StageController]) -> None:
    """Stop, deactivate and close every controller; errors are logged, never raised (this runs
    on the way out, when the other controllers must still be closed)."""
    for name, controller in controllers.items():
        try:
            controller.stop()
        except Exception:
            _logger.exception("stage %s: stop failed", name)
        try:
            controller.close()
        except Exception:
            _logger.exception("stage %s: close failed", name)


def rig_axes(config: RigConfig, controllers: Mapping[str, Stage]) -> RigAxes:
    bindings = {
        name: AxisBinding(name, a.stage, name, a.soft_min, a.soft_max, a.max_velocity)
        for name, a in config.axes.items()
    }
    return RigAxes(controllers, bindings, stale_after_s=config.limits.stage_stale_after_s)


def loop_settings(config: RigConfig) -> LoopSettings:
    controlled = next(b.name for b in config.bodies.values() if b.arm == "upper")
    return LoopSettings(
        period_s=config.loop.period_s,
        hard_min_separation_m=config.limits.hard_min_separation_m,
        stale_after_s=config.limits.stale_after_s,
        max_pose_jump_m=config.limits.max_pose_jump_m,
        auto_resume_s=config.limits.auto_resume_s,
        realtime_priority=config.loop.realtime_priority,
        controlled_body=controlled,
    )


#: A semi-infinite body is modelled 10 mm long by the kinematics (far beyond the view).
_LONG = 10e-3


def rig_kinematics(config: RigConfig) -> RigKinematics:
    """:func:`daemon.kinematics.default_rig` with the configured bodies' sizes and names (the
    mounting geometry, which the config does not give, is that function's)."""
    lower = next(b for b in config.bodies.values() if b.arm == "lower")
    upper = next(b for b in config.bodies.values() if b.arm == "upper")
    length = _LONG if math.isinf(lower.length_m) else lower.length_m
    rig = default_rig(diameter_a=lower.diameter_m, diameter_b=upper.diameter_m, length=length)
    return RigKinematics(
        Body(lower.name, rig.body_a.cylinders), Body(upper.name, rig.body_b.cylinders), rig.pivot
    )


def gains(config: RigConfig) -> ControlGains:
    """The controller's gains from ``[control]`` (diagonal matrices)."""
    c = config.control
    return ControlGains(
        K_pp=np.diag(c.K_pp),
        K_pd=np.diag(c.K_pd),
        K_rs=np.diag(c.K_rs),
        K_rd=np.diag(c.K_rd),
        margin=c.margin_m,
        eps_s=c.stuck_gain,
    )


def paper_control(config: RigConfig, kinematics: RigKinematics) -> PaperControl:
    """The paper's controller as ``config`` sets it up (gains, body b, posture control and the
    goniometers' soft limits): the one ``microrig run`` and ``microrig replay`` use."""
    posture = config.control.control_posture and {"arx", "ary"} <= set(config.axes)
    return PaperControl(
        kinematics,
        gains(config),
        controlled=loop_settings(config).controlled_body,
        control_posture=posture,
        posture_limits={
            name: (config.axes[name].soft_min, config.axes[name].soft_max)
            for name in ("arx", "ary")
            if name in config.axes
        },
    )


def build_loop(
    config: RigConfig,
    cameras: Mapping[str, FrameSource],
    vision: PoseEstimator,
    kinematics: RigKinematics,
    controllers: Mapping[str, Stage],
    inbox: CommandInbox,
    sink: LoopSink,
    on_cycle_alive: Callable[[], None] | None = None,
    on_mode_change: Callable[[str, str], None] | None = None,
    realtime: bool = True,
    frame_trigger: Callable[[], None] | None = None,
) -> ControlLoop:
    """The loop of a started rig: the paper's controller over ``kinematics``, the geometry's
    ``body_separations``, the rig axes with their limits, the config's thresholds. The hooks
    are :class:`~daemon.runtime.loop.ControlLoop`'s (the sd_notify watchdog and ``STATUS=``)."""
    settings = loop_settings(config)
    if not realtime:
        settings = replace(settings, realtime_priority=None)
    control = paper_control(config, kinematics)
    return ControlLoop(
        cameras,
        vision,
        body_separations,
        control,
        rig_axes(config, controllers),
        settings,
        inbox,
        sink,
        on_cycle_alive=on_cycle_alive,
        on_mode_change=on_mode_change,
        frame_trigger=frame_trigger,
        occlusion=OcclusionBridge(kinematics, {b.name: b.arm for b in config.bodies.values()}),
    )

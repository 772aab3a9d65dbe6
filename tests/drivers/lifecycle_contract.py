"""The lifecycle contract (issue 17): one lifecycle for every device, run by the stage contract
(every stage driver on its emulator) and the camera contract (simulated, replay and fake GigE
cameras) alike.

Use it as a mixin: the concrete class gives ``lifecycle_device()``, a new unconfigured device
and what to call after the test (closing an emulator, say). The expectations are written out
here, from ros2_control's lifecycle (``drivers.lifecycle`` describes it), not read from the
code under test.

The device hooks are observed by wrapping them on the instance: their names are the same for
every kind of device (``_do_open``, ``_do_close``, ``_do_activate``, ``_do_deactivate``).
"""

from __future__ import annotations

import collections
import itertools
from collections.abc import Callable, Iterator

import pytest

from drivers.errors import DeviceError, DisconnectedError, LifecycleError, NotConfiguredError
from drivers.lifecycle import Lifecycle, LifecycleDevice

UNC, INA, ACT, FIN = Lifecycle.UNCONFIGURED, Lifecycle.INACTIVE, Lifecycle.ACTIVE, Lifecycle.FINALIZED
TRANSITIONS = ("configure", "activate", "deactivate", "close")
HOOKS = ("_do_open", "_do_close", "_do_activate", "_do_deactivate")

#: (state, transition) -> (the state it leads to, the device hooks it calls once each).
LEGAL: dict[tuple[Lifecycle, str], tuple[Lifecycle, tuple[str, ...]]] = {
    (UNC, "configure"): (INA, ("_do_open",)),
    (UNC, "close"): (FIN, ()),  # nothing was opened
    (INA, "activate"): (ACT, ("_do_activate",)),
    (INA, "close"): (FIN, ("_do_close",)),
    (ACT, "deactivate"): (INA, ("_do_deactivate",)),
    (ACT, "close"): (FIN, ("_do_deactivate", "_do_close")),
    (FIN, "close"): (FIN, ()),  # idempotent
}
ILLEGAL = [(s, t) for s, t in itertools.product((UNC, INA, ACT, FIN), TRANSITIONS) if (s, t) not in LEGAL]


class HookSpy:
    """Counts the device hook calls of one device; ``fail_next[hook]`` makes its next call raise
    that error instead of running."""

    def __init__(self, device: LifecycleDevice) -> None:
        self.calls: collections.Counter[str] = collections.Counter()
        self.fail_next: dict[str, DeviceError] = {}
        for name in HOOKS:
            setattr(device, name, self._wrap(name, getattr(device, name)))

    def _wrap(self, name: str, real: Callable[[], object]) -> Callable[[], object]:
        def hook() -> object:
            self.calls[name] += 1
            error = self.fail_next.pop(name, None)
            if error is not None:
                raise error
            return real()

        return hook

    def since(self, before: collections.Counter[str]) -> dict[str, int]:
        return {k: n for k, n in (self.calls - before).items() if n}


class LifecycleContract:
    # -- to be given by the concrete test class ---------------------------------------------
    def lifecycle_device(self) -> tuple[LifecycleDevice, Callable[[], None]]:
        raise NotImplementedError

    # -- helpers -----------------------------------------------------------------------------
    @pytest.fixture
    def fresh(self) -> Iterator[Callable[[], tuple[LifecycleDevice, HookSpy]]]:
        made: list[tuple[LifecycleDevice, Callable[[], None]]] = []

        def make() -> tuple[LifecycleDevice, HookSpy]:
            device, cleanup = self.lifecycle_device()
            made.append((device, cleanup))
            assert device.lifecycle is UNC
            return device, HookSpy(device)

        yield make
        for device, cleanup in made:
            device.close()
            cleanup()

    @staticmethod
    def bring_to(device: LifecycleDevice, state: Lifecycle) -> None:
        path = {UNC: [], INA: ["configure"], ACT: ["configure", "activate"], FIN: ["configure", "close"]}[
            state
        ]
        for transition in path:
            getattr(device, transition)()
        assert device.lifecycle is state

    # -- the contract ------------------------------------------------------------------------
    @pytest.mark.parametrize(("state", "transition"), list(LEGAL), ids=lambda v: getattr(v, "value", v))
    def test_lifecycle_legal_transition(self, fresh, state: Lifecycle, transition: str):
        device, spy = fresh()
        self.bring_to(device, state)
        before = collections.Counter(spy.calls)
        getattr(device, transition)()
        after, hooks = LEGAL[(state, transition)]
        assert device.lifecycle is after
        assert spy.since(before) == dict.fromkeys(hooks, 1)

    @pytest.mark.parametrize(("state", "transition"), ILLEGAL, ids=lambda v: getattr(v, "value", v))
    def test_lifecycle_illegal_transition_raises_the_one_error(
        self, fresh, state: Lifecycle, transition: str
    ):
        device, spy = fresh()
        self.bring_to(device, state)
        before = collections.Counter(spy.calls)
        with pytest.raises(LifecycleError) as caught:
            getattr(device, transition)()
        err = caught.value
        assert isinstance(err, NotConfiguredError) and isinstance(err, DeviceError)
        assert err.device == device.device_label and err.state is state and err.transition == transition
        text = str(err)
        assert device.device_label in text and f"{transition}()" in text and f"not {state.value}" in text
        assert device.lifecycle is state  # nothing was done
        assert spy.since(before) == {}

    def test_lifecycle_hooks_run_once_per_transition(self, fresh):
        device, spy = fresh()
        device.configure()
        device.activate()
        device.deactivate()
        device.activate()
        device.close()
        device.close()
        assert spy.calls == {"_do_open": 1, "_do_activate": 2, "_do_deactivate": 2, "_do_close": 1}

    def test_lifecycle_with_configures_and_closes_never_activates(self, fresh):
        device, spy = fresh()
        with device as entered:
            assert entered is device
            assert device.lifecycle is INA
            assert spy.calls == {"_do_open": 1}
        assert device.lifecycle is FIN
        assert spy.calls == {"_do_open": 1, "_do_close": 1}

    def test_lifecycle_with_closes_an_active_device_on_an_exception(self, fresh):
        device, spy = fresh()
        with pytest.raises(ZeroDivisionError), device:
            device.activate()
            raise ZeroDivisionError
        assert device.lifecycle is FIN
        assert spy.calls == {"_do_open": 1, "_do_activate": 1, "_do_deactivate": 1, "_do_close": 1}

    def test_lifecycle_with_refuses_a_configured_device(self, fresh):
        device, spy = fresh()
        device.configure()
        with (
            pytest.raises(LifecycleError, match=r"configure\(\) needs state unconfigured, not inactive"),
            device,
        ):
            pytest.fail("entered a block with a device configured elsewhere")
        assert device.lifecycle is INA and spy.calls == {"_do_open": 1}

    def test_lifecycle_failed_configure_stays_unconfigured_and_may_be_retried(self, fresh):
        device, spy = fresh()
        spy.fail_next["_do_open"] = DisconnectedError(device.device_label, "unplugged")
        with pytest.raises(DisconnectedError, match="unplugged"):
            device.configure()
        assert device.lifecycle is UNC
        device.configure()
        assert device.lifecycle is INA and spy.calls["_do_open"] == 2

    def test_lifecycle_failed_activate_stays_inactive_and_may_be_retried(self, fresh):
        device, spy = fresh()
        device.configure()
        spy.fail_next["_do_activate"] = DeviceError(device.device_label, "refused")
        with pytest.raises(DeviceError, match="refused"):
            device.activate()
        assert device.lifecycle is INA
        device.activate()
        assert device.lifecycle is ACT and spy.calls["_do_activate"] == 2

    def test_lifecycle_failed_deactivate_still_leaves_it_inactive(self, fresh):
        device, spy = fresh()
        self.bring_to(device, ACT)
        spy.fail_next["_do_deactivate"] = DeviceError(device.device_label, "no stop")
        with pytest.raises(DeviceError, match="no stop"):
            device.deactivate()
        assert device.lifecycle is INA
        with pytest.raises(LifecycleError):
            device.deactivate()
        device.close()
        assert device.lifecycle is FIN and spy.calls["_do_close"] == 1

    def test_lifecycle_close_goes_on_when_its_deactivate_fails(self, fresh):
        device, spy = fresh()
        self.bring_to(device, ACT)
        spy.fail_next["_do_deactivate"] = DeviceError(device.device_label, "no stop")
        device.close()  # the deactivation's error is logged: the device is released anyway
        assert device.lifecycle is FIN
        assert spy.calls["_do_deactivate"] == 1 and spy.calls["_do_close"] == 1

"""How deep the property tests go: ``MICRORIG_TEST_DEPTH=ci`` (the default, ``make test``) or
``full`` (``make test-full``: today's example counts).

A test asks for ``@settings(max_examples=examples(N))``: N examples under ``full``, about an
eighth (never fewer than one) under ``ci``. Every test still runs under ``ci``; a property whose
cases must each be seen (families, finiteness) adds :func:`every`'s explicit examples, so the
reduced count cannot skip one. A parametrization over interchangeable instances (camera i and
camera j) takes :func:`cases`: every value under ``full``, the first under ``ci``. Fixed
real-time windows that ``ci`` shortens say so, and why the shorter one still has power, where
they are set (``full()`` picks). The two hypothesis profiles (for tests with no explicit count)
are registered and loaded by ``tests/conftest.py``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any, TypeVar

from hypothesis import HealthCheck, example, settings

F = TypeVar("F", bound=Callable[..., Any])

ENV = "MICRORIG_TEST_DEPTH"
DEPTHS = ("ci", "full")
CI_SHARE = 8
"""Under ``ci`` a test runs 1/CI_SHARE of its full examples (rounded up)."""


class TestDepthError(ValueError):
    """MICRORIG_TEST_DEPTH names no depth."""

    __test__ = False  # not a test class, despite its name


def depth() -> str:
    """The depth asked for in the environment (``ci`` when unset or empty)."""
    value = os.environ.get(ENV, "").strip().lower() or "ci"
    if value not in DEPTHS:
        raise TestDepthError(f"{ENV}={os.environ[ENV]!r}: expected one of {', '.join(DEPTHS)}")
    return value


def full() -> bool:
    return depth() == "full"


def examples(n: int) -> int:
    """``n`` examples under ``full``, ``ceil(n / CI_SHARE)`` (>= 1) under ``ci``."""
    if n < 1:
        raise ValueError(f"examples({n}): a test needs at least one example")
    return n if full() else max(1, math.ceil(n / CI_SHARE))


def cases(values: list[Any] | tuple[Any, ...], ci: int = 1) -> list[Any]:
    """A parametrization's values: all under ``full``, the first ``ci`` under ``ci`` (for cases
    that run the same code on another instance, e.g. camera i and camera j, each taking seconds
    of real time)."""
    if ci < 1 or not values:
        raise ValueError(f"cases({values!r}, ci={ci}): keep at least one case")
    return list(values) if full() else list(values)[:ci]


HYPOTHESIS_DEFAULT_EXAMPLES = 100  # hypothesis's own default, today's count for tests that set none


def register_profiles() -> None:
    """Register ``ci`` and ``full`` and load the one :func:`depth` names. No per-example deadline
    in either: a shared 2-core machine makes any deadline a flake; pytest-timeout catches hangs."""
    common = {"deadline": None, "suppress_health_check": [HealthCheck.too_slow]}
    settings.register_profile("full", max_examples=HYPOTHESIS_DEFAULT_EXAMPLES, **common)
    settings.register_profile(
        "ci", max_examples=math.ceil(HYPOTHESIS_DEFAULT_EXAMPLES / CI_SHARE), **common
    )
    settings.load_profile(depth())


def every(**choices: Any) -> Callable[[F], F]:
    """Explicit hypothesis examples in which every value of every listed choice appears at least
    once (they run at every depth, before the drawn ones), so ``ci``'s few drawn examples cannot
    miss a family. A list or tuple is a choice (cycled; the longest sets the count); anything
    else is a fixed value. Keywords name the test's arguments::

        @every(seed=0, fin=FINITENESS_VALUES, family=DEGENERATE_FAMILIES)
    """
    lists = {k: list(v) for k, v in choices.items() if isinstance(v, (list, tuple))}
    if not lists or any(not v for v in lists.values()):
        raise ValueError("every(): give at least one non-empty list of choices")
    count = max(len(v) for v in lists.values())

    def decorate(test: F) -> F:
        for i in reversed(range(count)):
            kwargs = {k: (lists[k][i % len(lists[k])] if k in lists else v) for k, v in choices.items()}
            test = example(**kwargs)(test)
        return test

    return decorate

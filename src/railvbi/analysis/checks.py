"""Checks around a run: the work a scenario asks for, whether it looks plausible, and whether its
state stays finite while it runs.

Before stepping (:func:`preflight`, one call for ``railvbi run`` in process or over Zenoh and for
``railvbi service interface``):

- :func:`estimate_work`: steps, memory and wall time of the run, from the scenario alone (nothing
  is built). A run whose estimate does not fit (memory beyond what the machine has available, or
  longer than :attr:`Limits.max_seconds`) is refused with the estimate in the message
  (:class:`WorkRefused`, exit 2) unless the caller insists (``--force``); a long one is warned of.
- :func:`check_integrator`: an integrator unstable with the model is refused
  (:class:`UnstableIntegrator`, exit 2).
- :func:`plausibility`: :class:`Finding` s for values that are legal but probably not what was
  meant (docs/guide/checks.md lists every rule and its threshold). They are printed as
  ``warning:`` lines; in strict mode the first one is an error (:class:`Implausible`, exit 2).

While stepping (:class:`StateGuard`): a run whose state becomes non-finite or blows up stops with
:class:`StateDiverged` (exit 1) naming the quantity, the step and the likely cause, so that no
result file ever holds NaN or inf. :func:`numerics` turns floating-point faults and
ill-conditioning warnings of numpy/scipy into those typed errors instead of stray warnings."""

from __future__ import annotations

from collections.abc import Callable

from railvbi.analysis.plausibility import Implausible, plausibility
from railvbi.analysis.work import (
    DEFAULT_LIMITS,
    Limits,
    WorkEstimate,
    WorkRefused,
    check_work,
    estimate_work,
)
from railvbi.errors import InputError
from railvbi.scenario.model import Scenario


class UnstableIntegrator(InputError):
    """An integrator that is unstable with the scenario's model, refused before any step. Exit 2."""


def massive_contacts(sc: Scenario) -> list[int]:
    """The vehicles whose contacts carry a mass (wheels or wheelsets)."""
    return [
        k
        for k, v in enumerate(sc.vehicles)
        if v["kind"] in ("car2d", "car3d") or (v["kind"] == "sprung_mass" and v["wheel_mass"] > 0)
    ]


def check_integrator(
    sc: Scenario, force: bool = False, warn: Callable[[str], None] | None = None
) -> None:
    """Refuse (:class:`UnstableIntegrator`) ``run.integrator = "newmark"`` with contacts that
    carry a mass: Newmark with the equilibrium at the step end lets the contact force of a wheel
    mass on a constraint grow without bound (docs/theory/index.md, Time integration;
    tests/verification/test_integrator_choice.py). The default, generalized-alpha, is stable."""
    massive = massive_contacts(sc)
    if sc.run["integrator"] == "newmark" and massive:
        k = massive[0]
        what = sc.vehicles[k]["kind"]
        text = (
            f'{sc.path}: run.integrator: "newmark" is unstable with contacts that carry a mass '
            f"(the wheels of vehicle {k}, a {what}): the contact forces grow without bound; use "
            '"generalized-alpha" (--set run.integrator=generalized-alpha)'
        )
        if not force:
            raise UnstableIntegrator(text)
        if warn is not None:
            warn(f"{text} (running anyway: --force, to study the instability)")


def preflight(
    sc: Scenario,
    *,
    force: bool = False,
    strict: bool = False,
    warn: Callable[[str], None] | None = None,
    out_dir=None,
    limits: Limits | None = None,
) -> WorkEstimate:
    """Every check before a run: plausibility (warned of, or an error if ``strict``) and the work
    estimate (refused if it does not fit, unless ``force``; announced if long).

    ``warn(text)`` receives each warning line (without the ``warning:`` prefix). Raises
    :class:`Implausible` or :class:`WorkRefused`; returns the estimate.
    """
    limits = limits or DEFAULT_LIMITS
    warn = warn or (lambda text: None)
    check_integrator(sc, force, warn)
    findings = plausibility(sc)
    if strict and findings:
        more = f" (and {len(findings) - 1} more)" if len(findings) > 1 else ""
        raise Implausible(f"{sc.path}: {findings[0]}{more} [--strict]")
    for f in findings:
        warn(f"{sc.path}: {f}")
    est = estimate_work(sc)
    problems = check_work(sc, est, limits, out_dir)
    if problems and not force:
        raise WorkRefused(
            f"{sc.path}: run refused: {est.describe()}; {'; '.join(problems)} (--force runs it anyway)"
        )
    if problems:
        warn(f"{sc.path}: {est.describe()}; {'; '.join(problems)} (running anyway: --force)")
    elif est.seconds > limits.warn_seconds:
        warn(f"{sc.path}: a long run: {est.describe()}")
    return est

"""Typed use of the public API: ``tests/test_public_api.py`` runs mypy on this file."""

from __future__ import annotations

from pathlib import Path

import certify


def use(path: str, out: Path) -> int:
    model: certify.Model = certify.load_model(path, overrides={"b": 0.5})
    settings: certify.CheckSettings = certify.CheckSettings(samples=100, seed=1)
    report: certify.CheckReport = certify.check(model, settings, jobs=1, prove=False)
    first: certify.ConditionResult = report.conditions[0]
    status: str = first.status
    proof = certify.prove(model, overrides={"b": 0.5}, barriers=False)
    ok: bool = certify.verify(proof).ok and certify.verify(out / "proof.json").ok
    run: certify.SimulationResult = certify.simulate(model, "sontag", t_final=1.0)
    summary: dict[str, object] = run.summary()
    data = certify.write_report(path, out, settings, simulate="no")
    try:
        certify.check(model, settings, jobs=0)
    except certify.UsageError as exc:
        status += str(exc)
    except certify.CertifyError:
        raise
    return report.exit_code + data.check.exit_code + int(ok) + len(summary) + len(status)

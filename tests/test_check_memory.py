"""A condition that runs out of memory is inconclusive with the reason; the check goes on.

(A red-team model with exp(−1e9·…) terms made sympy's factoring in one condition's search
raise MemoryError, which ended the whole check with a traceback.)"""

from __future__ import annotations

import certify
from certify.cli import main
from certify.conditions._lyapunov_dscp import DSCPCondition
from certify.model.loader import load_model


def _no_memory(self, settings):
    raise MemoryError


def test_one_condition_out_of_memory_is_inconclusive(monkeypatch):
    monkeypatch.setattr(DSCPCondition, "check", _no_memory)
    report = certify.check(load_model("models/scalar_delay.toml"), certify.CheckSettings(samples=300, seed=0))
    by_id = {c.id: c for c in report.conditions}
    dscp = by_id["dscp[s1]"]
    assert dscp.status == "inconclusive" and "ran out of memory" in dscp.message
    assert dscp.evidence["error"] == "MemoryError"
    assert by_id["mclf.decrease[s1]"].status in ("passed", "proved")


def test_cli_out_of_memory_elsewhere_is_a_clean_message(monkeypatch, capsys):
    import certify.cli.check as cli_check

    def boom(args):
        raise MemoryError

    monkeypatch.setattr(cli_check, "run", boom)
    parser_run = main(["check", "models/scalar_delay.toml", "--samples", "10"])
    err = capsys.readouterr().err
    assert parser_run == 2 and "out of memory" in err and "Traceback" not in err


def test_a_dead_worker_is_a_certify_error():
    """The CLI prints a CertifyError as one line (exit 2): a worker killed for memory is one."""
    from certify.errors import CertifyError, ResourceError

    assert issubclass(ResourceError, CertifyError) and issubclass(ResourceError, RuntimeError)

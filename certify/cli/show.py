"""``certify show MODEL``: the model and its derived quantities, readable."""

from __future__ import annotations

import argparse

import sympy as sp
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from certify.cli.args import add_model_arguments, load_from_args
from certify.model.system import Model

__all__ = ["add_arguments", "render", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_model_arguments(p)
    p.add_argument("--numeric", action="store_true",
                   help="substitute parameter values into the derived expressions")


def _fmt(expr, model: Model, numeric: bool) -> str:
    if isinstance(expr, sp.MatrixBase):
        items = [_fmt(x, model, numeric) for x in expr]
        return escape("[") + ", ".join(items) + "]"
    e = model.numeric(expr) if numeric else expr
    return escape(sp.sstr(sp.simplify(e) if numeric else e))


def render(model: Model, console: Console, numeric: bool = False) -> None:
    d = model.derived
    console.print(f"[bold]{model.title}[/bold]  ({model.name}, {model.source})")
    console.print(f"delay bound Δ = {model.delta}")
    if model.parameters:
        console.print("parameters: " + ", ".join(
            f"{k} = {model.values[s]}" for k, s in model.parameters.items()))
    t = Table(title="subsystems", show_lines=True)
    for col in ("name", "states", "inputs", "f", "g", "equilibrium", "region"):
        t.add_column(col)
    for sub in model.subsystems:
        t.add_row(sub.name, ", ".join(sub.states), ", ".join(sub.inputs) or "—",
                  escape("\n".join(f"{s}' = {sp.sstr(fx)}" for s, fx in zip(sub.states, sub.f))),
                  escape(sp.sstr(sub.g.tolist())),
                  ", ".join(map(str, sub.equilibrium)),
                  escape(", ".join(f"[{lo}, {hi}]" for lo, hi in sub.region)
                         + ("" if sub.region_given else " (default)")))
    console.print(t)
    for name, lt in d.lyapunov.items():
        t = Table(title=f"MCLF of {name} (Def. 4, eq. (5))", show_header=False, show_lines=True)
        t.add_column("quantity", style="bold")
        t.add_column("expression")
        rows = [("V = V1 + V2", lt.V), ("L_f V1", lt.LfV1), ("D⁺V2", lt.DV2), ("ρ(V)", lt.rho),
                ("Σ_j γ_ij(V_j)", lt.gamma_sum), (f"a_{name}", lt.a), (f"b_{name} = L_g V1", lt.LgV1)]
        for label, e in rows:
            t.add_row(label, _fmt(e, model, numeric))
        console.print(t)
    for name, bt in d.barriers.items():
        t = Table(title=f"MCBF {name} of {bt.subsystem} (Def. 6, eq. (8))", show_header=False,
                  show_lines=True)
        t.add_column("quantity", style="bold")
        t.add_column("expression")
        rows = [("h", bt.h), ("B = B1 + B2", bt.B), ("L_f B1", bt.LfB1), ("L_g B1 (A of (11))", bt.LgB1),
                ("D⁺B2", bt.DB2), ("η(h) − Σ χ(h_j)", bt.rhs), ("b of (11), corrected", bt.qp_b)]
        for label, e in rows:
            t.add_row(label, _fmt(e, model, numeric))
        console.print(t)
    for name, st in d.sliding.items():
        t = Table(title=f"sliding functional of {name} (eqs. (12)–(15))", show_header=False,
                  show_lines=True)
        t.add_column("quantity", style="bold")
        t.add_column("expression")
        for label, e in (("U", st.U), ("H", st.H), ("F = H f", st.F), ("G = H g", st.G), ("L", st.L)):
            t.add_row(label, _fmt(e, model, numeric))
        console.print(t)
        if st.cross_coupled:
            console.print(f"[yellow]note:[/yellow] barriers {', '.join(st.cross_coupled)} read other "
                          "subsystems' states; the paper's H_i (13) ignores their drift.")
    feats = model.features.symbols()
    console.print("features: " + escape(", ".join(str(s) for s in feats)))


def run(args: argparse.Namespace) -> int:
    model = load_from_args(args)
    render(model, Console(), numeric=args.numeric)
    return 0

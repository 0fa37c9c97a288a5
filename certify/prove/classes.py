"""One proof per structure class of a family: prove a class once, verify it once.

The local checker groups the instances of a family (``count = "p"`` tables) into
*structures* — translates of one representative sharing one derivation of their terms — and
each structure into *classes* of instances whose conditions are the same statement up to
renaming: equal per-index parameter values of the neighbourhood, equal region box and equal
equilibrium ``x*`` (:func:`certify.conditions.local.common.class_key`; the argument that this
is exact is in that docstring and in :mod:`certify.conditions.local`).  This module uses
that notion, for the kinds the local checker structures (``mclf.bounds``, Def. 4(i);
``mclf.decrease``, Def. 4(ii) eq. (5); ``dscp``, Def. 5), with one refinement: the checker's
key holds the region box and ``x*`` as floats (its samples are floats), a proof is about the
model's exact numbers, so the classes here are split further by the exact region box and
``x*`` of every slot (:func:`_exact_split`; per-index parameters must be exact floats,
:func:`_exact_keys`).  The class's key states the exact values where a float does not:

* **The class certificate.**  Each class is proved once, by the ordinary prover of its kind
  (:func:`certify.prove.model.prove_condition`), on the *class model* (:func:`class_model`):
  the structure's neighbourhood model — the representative's own derivation of its terms,
  over the states its condition reads — with the class's per-index parameter values.  Each of
  these conditions reads only the neighbourhood's states, so the statement over the
  neighbourhood is the statement over the whole network (for Def. 5 the ball is read on the
  whole ``φ``, DESIGN correction 3, and ``‖φ_N − x*‖ ≤ ‖φ − x*‖``).  When a class differs from
  the representative's in its region box or ``x*`` (not only in parameters), the neighbourhood
  model does not state its domain, and the class is proved on its first member in the full
  model instead.  The certificate is stored once, in the file's ``classes`` list, with the
  class's content (its key) stated.
* **Members.**  Every instance's claim (``method = "class_member"``) names its class and takes
  the class certificate's verdict; it carries no certificate of its own.
* **Verify trusts no mapping.**  :func:`check_classes` rebuilds the structures and classes from
  the model text, so a member stated in a class other than the one the model puts it in, a
  class whose stated key differs from the re-derived one, or a class certificate that does not
  re-check (against the class model rebuilt from the model) is rejected.  Each class
  certificate is re-checked once, however many members it has.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TYPE_CHECKING, Any

import numpy as np
import sympy as sp

from certify.conditions import catalogue
from certify.errors import CertifyError, ProofFileError
from certify.model.features import real_symbol
from certify.model.system import Model
from certify.prove.proof_file import Claim, NotAttempted, parse_claim

__all__ = [
    "METHOD",
    "FamilyClass",
    "check_classes",
    "class_json",
    "class_model",
    "family_classes",
    "member_claim",
]

METHOD = "class_member"

if TYPE_CHECKING:
    from certify.conditions.local.structure import Structure


def _local(name: str) -> ModuleType:
    """``certify.conditions.local.<name>``, imported when first used: a real cycle otherwise
    (``certify.conditions.small_gain`` imports ``certify.prove.small_gain``, which runs this
    package's ``__init__``, which imports this module, and ``certify.conditions.local`` imports
    ``certify.conditions.small_gain``)."""
    return importlib.import_module(f"certify.conditions.local.{name}")


@dataclass(frozen=True, eq=False)
class FamilyClass:
    """Class ``index`` of a structure ``st`` of ``kind``: its members (instance indices)."""

    kind: str
    st: Structure
    index: int
    members: tuple[int, ...]
    #: the members' region box and ``x*`` over the neighbourhood's states, exact (:func:`_domain`)
    domain: tuple = ()

    @property
    def name(self) -> str:
        """Names the class in the file: kind, structure and class number."""
        return f"{self.kind} {self.st.key} class {self.index}"

    @property
    def first(self) -> int:
        return self.members[0]

    def key_json(self) -> dict[str, Any]:
        """:func:`class_key` of the class, spelled out (floats: JSON keeps their ``repr``)."""
        pv, lo, hi, xe = _local("common").class_key(self.st, self.first)
        out: dict[str, Any] = {"parameters": {str(s): v for s, v in zip(self.st.params, pv)},
                               "states": list(self.st.nbhd.states), "lo": list(lo), "hi": list(hi),
                               "x_eq": list(xe)}
        # the exact values, where a float does not say them (the class split is exact)
        exact = dict(zip(("lo", "hi", "x_eq"), self.domain))
        for fld, vals in exact.items():
            if any(sp.Rational(repr(f)) != v for f, v in zip(out[fld], vals)):
                out.setdefault("exact", {})[fld] = [str(v) for v in vals]
        return out


def family_classes(model: Model) -> dict[str, tuple[FamilyClass, int]]:
    """Condition id → (its class, the instance's index in its structure), for every instance
    of a structure with more than one instance (families only: a model without ``count``
    tables has none, and is proved condition by condition)."""
    if not any(f.kind == "lyapunov" and f.count > 1 for f in model.families):
        return {}
    structure, common = _local("structure"), _local("common")
    out: dict[str, tuple[FamilyClass, int]] = {}
    cache: dict[str, tuple] = {}  # subsystem -> its exact region and x*
    for kind in structure.STRUCTURED_KINDS:
        for st in structure.structures(model, kind):
            if len(st.instances) < 2:
                continue
            of, _reps, _sizes = common.classes(st)
            if not _exact_keys(model, st, of):
                continue
            of, domains = _exact_split(model, st, of, cache)
            order = np.argsort(of, kind="stable")
            cut = np.r_[0, np.cumsum(np.bincount(of))]
            for c in range(len(cut) - 1):
                fc = FamilyClass(kind, st, c, tuple(int(k) for k in order[cut[c]:cut[c + 1]]), domains[c])
                for k in fc.members:
                    out[catalogue.condition_id(kind, st.instances[k])] = (fc, k)
    return out


def _exact_keys(model: Model, st: Structure, of: np.ndarray) -> bool:
    """The class key holds per-index parameters as floats; a proof is about exact values, so
    every member's exact values must be its class's (else the structure is proved instance by
    instance).  Also, the class model reads the value back from the float
    (:func:`certify.conditions.local.common.instance_model`), so it must be that value."""
    if not st.params:
        return True
    rep_names = [sub.name for sub in st.nbhd.subsystems]
    first: dict[int, tuple] = {}
    for k, names in enumerate(st.slots):
        slot = dict(zip(rep_names, names))
        vals = []
        for q, sym in enumerate(st.params):
            owner, _, lname = sym.name.rpartition(".")
            v = model.values[real_symbol(f"{slot[owner]}.{lname}")]
            if v != sp.Rational(repr(float(st.param_values[k, q]))):
                return False
            vals.append(v)
        if first.setdefault(int(of[k]), tuple(vals)) != tuple(vals):
            return False
    return True


def _slot_domain(model: Model, name: str, cache: dict[str, tuple]) -> tuple:
    """``(lo, hi, x*)`` of subsystem ``name``, the model's exact numbers, and a small id of
    that triple (equal ids: equal triples), both cached in ``cache``."""
    got = cache.get(name)
    if got is None:
        sub = model.subsystem(name)
        dom = (tuple(a for a, _ in sub.region), tuple(b for _, b in sub.region),
               tuple(model.numeric(e) for e in sub.equilibrium))
        ids = cache.setdefault("", {})  # (no subsystem is named "")
        got = cache[name] = (dom, ids.setdefault(dom, len(ids)))
    return got


def _domain(model: Model, st: Structure, k: int, cache: dict[str, tuple]) -> tuple:
    """Instance ``k``'s ``(lo, hi, x*)`` over the neighbourhood's states (slot by slot, in the
    order of ``st.nbhd.states``), as the model's exact numbers (``cache``: :func:`_slot_domain`)."""
    parts = [_slot_domain(model, n, cache)[0] for n in st.slots[k]]
    return tuple(tuple(v for part in parts for v in part[f]) for f in range(3))


def _exact_split(model: Model, st: Structure, of: np.ndarray, cache: dict[str, tuple]
                 ) -> tuple[np.ndarray, dict[int, tuple]]:
    """The classes ``of`` (float keys: what the checker samples) split by the exact region box
    and ``x*`` of every slot, numbered by first member as
    :func:`certify.conditions.local.common.classes` numbers them, and the exact domain of each
    class (:func:`_domain`).  Two bounds that round to one float are different statements (a
    region ``y ≤ 2 + 10⁻²⁰``, an ``x* = 1 + 10⁻²⁰``); a proof is about the exact one, so such
    instances are not one class."""
    index: dict[tuple, int] = {}
    out = np.empty_like(of)
    domains: dict[int, tuple] = {}
    for k, names in enumerate(st.slots):
        c = index.setdefault((int(of[k]), *(_slot_domain(model, n, cache)[1] for n in names)), len(index))
        if c not in domains:
            domains[c] = _domain(model, st, k, cache)
        out[k] = c
    return out, domains


def class_model(model: Model, fc: FamilyClass) -> tuple[Model, str]:
    """``(model, subject)`` the class certificate is stated on (module docstring): the
    neighbourhood model with the class's parameter values and the representative as subject,
    or the full model and the class's first member when its region box or ``x*`` differ from
    the representative's."""
    st = fc.st
    r = st.instances.index(st.representative)
    k = fc.first
    if fc.domain != _domain(model, st, r, {}):
        return model, st.instances[k]
    cm = _local("common").instance_model(st, k)
    if cm is not st.nbhd:
        # the neighbourhood's terms are symbolic in the parameters (values enter through
        # Model.numeric), so the class model shares them; its own derivation would look for
        # the neighbours' functionals, which the neighbourhood model does not hold
        cm.__dict__.setdefault("derived", st.nbhd.derived)
    return cm, st.representative


def _renaming(fc: FamilyClass, subject: str, k: int) -> str:
    st = fc.st
    if subject != st.representative:  # proved on the full model, in the first member's names
        smap = dict(zip(st.slots[fc.first], st.slots[k]))
    else:
        smap = st.renaming(k)
    return ", ".join(f"{a}->{b}" for a, b in smap.items())


def _member_statement(fc: FamilyClass, k: int, subject: str) -> str:
    """What instance ``k``'s claim states: its class's statement, renamed (nothing more)."""
    return (f"the statement of class {fc.name!r} (stated for {subject}) with the subsystems renamed "
            f"{_renaming(fc, subject, k)}")


def member_claim(fc: FamilyClass, k: int, subject: str, cert: Claim | NotAttempted) -> Claim | NotAttempted:
    """Instance ``k``'s entry: the class certificate's verdict, naming the class."""
    cid = catalogue.condition_id(fc.kind, fc.st.instances[k])
    if isinstance(cert, NotAttempted):
        return NotAttempted(cid, f"as its class ({fc.name}): {cert.reason}")
    stmt = _member_statement(fc, k, subject)
    if cert.verdict == "not_proved":
        return Claim(id=cid, kind=fc.kind, subject=fc.st.instances[k], ref=cert.ref, method="none",
                     verdict="not_proved", statement=stmt, region={"class": fc.name}, certificate=None,
                     reason=f"as its class: {cert.reason}")
    return Claim(id=cid, kind=fc.kind, subject=fc.st.instances[k], ref=cert.ref, method=METHOD,
                 verdict=cert.verdict, statement=stmt, region={"class": fc.name},
                 certificate={"class": fc.name}, reason=f"{cert.verdict} once for its class ({cert.method})")


def class_json(fc: FamilyClass, subject: str, cert: Claim | NotAttempted) -> dict[str, Any]:
    """The file's entry of a class: its key, members, and the certificate (stored once)."""
    out: dict[str, Any] = {"name": fc.name, "kind": fc.kind, "structure": fc.st.key,
                           "first": fc.st.instances[fc.first], "members": len(fc.members),
                           "subject": subject, "key": fc.key_json()}
    if isinstance(cert, NotAttempted):
        out["not_attempted"] = cert.reason
    else:
        out["claim"] = cert.to_json()
    return out


def check_classes(model: Model, entries: Sequence[Mapping[str, Any]], claims: Sequence[Claim],
                  verify_claim
                  ) -> tuple[dict[str, tuple[bool, str]], list[tuple[str, bool | None, str, str | None]]]:
    """Re-check the members' claims of a proof file against the classes re-derived from ``model``.

    Returns ``({member claim id: (ok, reason)}, [(class name, ok, reason, its verdict)])``: each class
    entry's certificate is re-checked once (``verify_claim(class model, claim)``) and every
    ``class_member`` claim is accepted only if the model puts its instance in the class it
    names, that class's stated key is the re-derived one, and its certificate re-checks with
    the member's verdict.  Claims of other methods are not in the first dict.
    """
    try:
        derived = family_classes(model)
    except CertifyError as exc:
        derived = {}
        why_none = f"the model's classes cannot be rebuilt: {exc}"
    else:
        why_none = "the model puts this condition in no class of identical conditions (its own structure)"
    by_name = {fc.name: fc for fc, _k in derived.values()}
    stated: dict[str, Mapping[str, Any]] = {}
    for i, e in enumerate(entries):
        if not isinstance(e, Mapping) or not isinstance(e.get("name"), str):
            raise ProofFileError(f"classes[{i}] must be an object with a 'name'")
        if e["name"] in stated:
            raise ProofFileError(f"classes[{i}]: class {e['name']!r} is listed twice")
        stated[e["name"]] = e
    # class -> (ok, reason, verdict); ok None: the class makes no claim (not proved, not attempted)
    results: dict[str, tuple[bool | None, str, str | None]] = {}

    def check_class(name: str) -> tuple[bool | None, str, str | None]:
        if name in results:
            return results[name]
        fc, e = by_name.get(name), stated.get(name)
        if fc is None:
            res = (False, "the model has no such class", None)
        elif e is None:
            res = (False, "the file has no entry for this class", None)
        elif e.get("key") != fc.key_json():
            res = (False, "the class's stated key (per-index parameters, region box, x*) differs from "
                          "the one re-derived from the model", None)
        elif e.get("members") != len(fc.members) or e.get("first") != fc.st.instances[fc.first]:
            res = (False, "the class's stated members differ from the model's", None)
        elif "claim" not in e:
            res = (None, f"not attempted: {e.get('not_attempted', '')}", None)
        else:
            cm, subject = class_model(model, fc)
            cert = parse_claim(e["claim"], f"class {name!r}: claim")
            if e.get("subject") != subject or cert.subject != subject or cert.kind != fc.kind:
                res = (False, f"the class certificate must be stated for {fc.kind}[{subject}]", None)
            elif cert.verdict not in ("proved", "falsified") or cert.certificate is None:
                res = (None, f"{cert.verdict}: {cert.reason}", cert.verdict)
            else:
                chk = verify_claim(cm, cert)
                res = (bool(chk.ok), f"{cert.method} certificate re-checked once: {chk.reason}", cert.verdict)
        results[name] = res
        return res

    members: dict[str, tuple[bool, str]] = {}
    for c in claims:
        if c.method != METHOD:
            continue
        fc = derived.get(c.id, (None, 0))[0]
        name = (c.certificate or {}).get("class")
        if fc is None:
            members[c.id] = (False, why_none)
        elif name != fc.name or dict(c.region) != {"class": fc.name}:
            members[c.id] = (False, f"the model puts {c.subject} in class {fc.name!r}, "
                                    f"not the stated {name!r}")
        else:
            ok, why, verdict = check_class(fc.name)
            if ok is False and fc.name in stated:  # the class's own line says why
                why = f"see the line of class {fc.name!r}"
            if ok is None:
                ok, why = False, f"the class has no certificate ({why})"
            elif ok and verdict != c.verdict:
                ok, why = False, f"the class certificate is {verdict}, the member claims {c.verdict}"
            if ok and c.statement != _member_statement(fc, derived[c.id][1], stated[fc.name]["subject"]):
                # the class proves its own statement: a member's may not say more (or other)
                members[c.id] = (False, "the member's statement is not its class's statement, renamed")
                continue
            members[c.id] = ((ok, f"member of {fc.name!r}; its class certificate re-checked once") if ok
                             else (ok, f"its class is rejected: {why}"))
    for name in stated:
        check_class(name)
    return members, [(n, ok, why, v) for n, (ok, why, v) in results.items()]

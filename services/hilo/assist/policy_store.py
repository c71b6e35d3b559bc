"""The assist policy in use, its checks, and its last good copy on disk (no bus).

``offer(pkg)`` runs every check and either swaps the policy in (saving it as the last good one)
or keeps the current one and says why: the model name, the sha256 of the bytes, the signature when
trusted keys are configured, finite tensors, tensors that fit the architecture exactly
(hilo.models.weights.verify with hilo.models.assist_policy), a controller that builds, a finite
torque within +-u_max on a probe state (the paper's mu_0), and a version newer than the one in use
(an old package replayed on the bus never replaces a newer policy)."""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hilo.models import assist_policy
from hilo.models import weights as wlib

log = logging.getLogger(__name__)


@dataclass
class PolicyStoreConfig:
    #: Where the last good policy is kept (`assist_policy.safetensors` + `.json`); "" keeps none.
    directory: str = "var/assist"
    #: signer -> Ed25519 public key (hex). Empty: signatures not required (until the signing issue).
    trusted_keys: dict[str, str] = field(default_factory=dict)
    #: The state every policy must answer with a finite, in-range torque: the paper's mu_0.
    probe_state: tuple[float, float, float, float] = (0.0, 0.0, 1.5, 1.5)


class PolicyStore:
    def __init__(self, cfg: PolicyStoreConfig | None = None, u_max_nm: float = 10.0):
        self.cfg = cfg or PolicyStoreConfig()
        self.u_max = u_max_nm
        self.controller = None
        self.package: wlib.WeightsPackage | None = None
        self.accepted = 0
        self.rejected = 0
        self.last_rejection = ""
        #: Why the policy saved in the directory could not be used at start ("" when there was none, or
        #: it was): a policy once learned for this joint that is gone, not a first session.
        self.saved_unusable = ""
        self._trusted = wlib.trusted_keys_from_hex(self.cfg.trusted_keys)
        self._seen_bad: set[tuple[int, str]] = set()  # rejected once: a republished copy is ignored quietly

    @property
    def version(self) -> int:
        return self.package.version if self.package is not None else -1

    @property
    def version_label(self) -> str:
        return f"v{self.package.version}:{self.package.sha256[:8]}" if self.package is not None else ""

    def check(self, pkg: wlib.WeightsPackage):
        """The controller of a package that passes every check, or WeightsRejected."""
        module = wlib.verify(
            pkg, assist_policy.build, expected_model=assist_policy.MODEL, trusted_keys=self._trusted
        )
        try:
            ctrl = assist_policy.controller(module)
            u = float(ctrl.act(np.asarray(self.cfg.probe_state, dtype=float)))
        except (
            ValueError,
            KeyError,
            RuntimeError,
            IndexError,
        ) as e:  # IndexError: a state index out of range
            raise wlib.WeightsRejected("shape", f"policy does not evaluate: {e}") from None
        if not math.isfinite(u) or abs(u) > self.u_max + 1e-9:
            raise wlib.WeightsRejected("finite", f"probe torque {u} outside +-{self.u_max} N m")
        return ctrl

    def candidate(self, pkg: wlib.WeightsPackage):
        """The controller of a package that passes every check (WeightsRejected otherwise), or None
        when it is the package in use already (the learner republishes it) or one rejected before."""
        cur = self.package
        if cur is not None and pkg.version == cur.version and pkg.sha256 == cur.sha256:
            return None
        if (pkg.version, pkg.sha256) in self._seen_bad:
            return None
        try:
            if pkg.version <= self.version:
                raise wlib.WeightsRejected("version", f"v{pkg.version} is not newer than v{self.version}")
            return self.check(pkg)
        except wlib.WeightsRejected as e:
            self._seen_bad.add((pkg.version, pkg.sha256))
            self.rejected += 1
            self.last_rejection = f"v{pkg.version}: {e}"
            log.warning("policy v%d rejected, keeping %s: %s", pkg.version, self.version_label or "none", e)
            raise

    def install(self, pkg: wlib.WeightsPackage, ctrl) -> None:
        """Swap in a checked policy (the caller holds its control lock: between two control steps)."""
        self.controller, self.package = ctrl, pkg
        self.accepted += 1
        log.info(
            "policy %s in use (predicted cost %s)", self.version_label, pkg.metrics.get("predicted_cost")
        )

    def save(self, pkg: wlib.WeightsPackage) -> None:
        if not self.cfg.directory:
            return
        try:
            wlib.save(pkg, self.cfg.directory, assist_policy.MODEL)
        except OSError as e:  # a full disk must not stop the joint
            log.warning("could not save the policy: %s", e)

    def offer(self, pkg: wlib.WeightsPackage, save: bool = True) -> tuple[bool, str]:
        """candidate + install + save in one call (no lock: for callers without a control loop)."""
        try:
            ctrl = self.candidate(pkg)
        except wlib.WeightsRejected as e:
            return False, str(e)
        if ctrl is None:
            return False, "already in use or rejected before"
        self.install(pkg, ctrl)
        if save:
            self.save(pkg)
        return True, ""

    def load_last_good(self) -> bool:
        """Install the policy saved in the directory. False when there is none, and when there is one
        that cannot be used (unreadable, torn, rejected): then `saved_unusable` is set."""
        d = self.cfg.directory
        self.saved_unusable = ""
        files = [Path(d) / f"{assist_policy.MODEL}.{ext}" for ext in ("json", "safetensors")] if d else []
        if not any(f.exists() for f in files):
            return False
        try:
            pkg = wlib.load(d, assist_policy.MODEL)
        except (OSError, ValueError, KeyError) as e:
            log.warning("last good policy in %s unreadable: %s", d, e)
            self.saved_unusable = str(e)
            return False
        ok, why = self.offer(pkg, save=False)
        if ok:
            log.info("loaded the last good policy %s from %s", self.version_label, d)
        else:
            self.saved_unusable = why
        return ok

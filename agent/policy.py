"""The GNN readout policy (SPEC e) and its artifact: TorchScript weights plus a JSON manifest.

u_i = clip(W₂·tanh(W₁·z_i + b₁) + b₂, ±a_max), z_i the flattened K+1 aggregation blocks. The
weights are shared by all robots. The artifact is one TorchScript file that carries its manifest
as an extra file (`manifest.json`). The loader checks the manifest against the features this
agent computes and refuses a mismatch with one clear line.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import torch
from torch import nn

from agent.errors import ConfigError
from agent.features import (
    DEFAULT_EXCHANGES,
    EXCHANGE_MODES,
    FEATURE_VERSION,
    n_features,
    n_group_inputs,
)

MANIFEST_SCHEMA = 1
MANIFEST_FILE = "manifest.json"
HIDDEN = 64


@contextmanager
def _quiet_jit():
    """torch 2.13 deprecates TorchScript; the product ships TorchScript on purpose."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning, module=r"torch\.jit")
        yield


ARCHITECTURES = ("mlp", "mlp+linear")


class Readout(nn.Module):
    """A fixed input scale, one hidden layer of tanh units, a linear output of size D, clipped
    to ±a_max. The scale is set once from training data and saved with the weights.

    Architecture "mlp+linear" adds a learned linear path from the inputs to the output. The
    expert's local part is linear in the summed features, and a linear map extrapolates exactly
    to neighbour counts never seen in training, where saturating tanh units cannot.
    """

    def __init__(
        self,
        in_features: int,
        dim: int,
        hidden: int = HIDDEN,
        a_max: float = 1.0,
        architecture: str = "mlp",
    ):
        super().__init__()
        self.register_buffer("in_scale", torch.ones(in_features))
        self.hidden = nn.Linear(in_features, hidden)
        self.out = nn.Linear(hidden, dim)
        # Zero for "mlp" (and frozen by the trainer), learned for "mlp+linear".
        self.linear = nn.Linear(in_features, dim, bias=False)
        nn.init.zeros_(self.linear.weight)
        self.a_max = a_max

    def raw(self, z: torch.Tensor) -> torch.Tensor:
        """Unclipped output, for training."""
        zs = z / self.in_scale
        return self.out(torch.tanh(self.hidden(zs))) + self.linear(zs)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.raw(z), -self.a_max, self.a_max)


def n_inputs(dim: int, exchanges: int, group_relay: bool) -> int:
    """Policy inputs: the K + 1 blocks of F features, plus the group relay's when used."""
    return (exchanges + 1) * n_features(dim) + (
        n_group_inputs(dim, exchanges) if group_relay else 0
    )


def build(
    dim: int,
    exchanges: int = DEFAULT_EXCHANGES,
    a_max: float = 1.0,
    architecture: str = "mlp",
    hidden: int = HIDDEN,
    group_relay: bool = False,
) -> Readout:
    if architecture not in ARCHITECTURES:
        raise ConfigError(f"architecture: unknown {architecture!r} (choose from {ARCHITECTURES})")
    inputs = n_inputs(dim, exchanges, group_relay)
    model = Readout(inputs, dim, hidden=hidden, a_max=a_max)
    model.linear.weight.requires_grad_(architecture == "mlp+linear")
    return model.double()


@dataclass(frozen=True)
class Manifest:
    feature_version: str
    dim: int
    exchanges: int  # K
    n_features: int  # F, length of x_i
    exchange: str  # "sum" (paper) or "mean" (degree-normalised relay)
    architecture: str  # "mlp" (paper) or "mlp+linear"
    group_relay: bool  # relays per-group mass blocks (agent.features, "Group relay")
    a_max: float
    training: dict  # the training configuration
    data_hash: str  # hash of the training-data settings
    metrics: dict  # validation metrics at export

    def check(self, dim: int, exchanges: int | None = None) -> None:
        """Refuse a policy trained on features other than those computed here. K is taken from
        the manifest unless the caller needs a particular one."""
        expected = {"feature_version": FEATURE_VERSION, "dim": dim, "n_features": n_features(dim)}
        if exchanges is not None:
            expected["exchanges"] = exchanges
        for field, want in expected.items():
            got = getattr(self, field)
            if got != want:
                raise ConfigError(f"policy: manifest {field} is {got!r}, this agent needs {want!r}")
        if self.architecture not in ARCHITECTURES:
            raise ConfigError(
                f"policy: manifest architecture is {self.architecture!r}, "
                f"expected one of {ARCHITECTURES}"
            )
        if self.exchange not in EXCHANGE_MODES:
            raise ConfigError(
                f"policy: manifest exchange is {self.exchange!r}, expected one of {EXCHANGE_MODES}"
            )


def settings_hash(settings: dict) -> str:
    """A short stable hash of the training-data settings."""
    blob = json.dumps(settings, sort_keys=True, default=str).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def export(model: Readout, manifest: Manifest, path: str | Path) -> Path:
    """Save the model as TorchScript with its manifest inside."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    doc = {"schema": MANIFEST_SCHEMA, **manifest.__dict__}
    with _quiet_jit():
        scripted = torch.jit.script(model.eval())
        torch.jit.save(scripted, str(path), _extra_files={MANIFEST_FILE: json.dumps(doc)})
    return path


@dataclass
class Policy:
    """A loaded policy: the TorchScript module, its manifest, and numpy copies of its weights."""

    module: torch.jit.ScriptModule
    manifest: Manifest
    in_scale: np.ndarray  # ((K+1)F,)
    w1: np.ndarray  # (H, (K+1)F)
    b1: np.ndarray  # (H,)
    w2: np.ndarray  # (D, H)
    b2: np.ndarray  # (D,)
    w_lin: np.ndarray  # (D, (K+1)F), zero for the plain "mlp"

    def __post_init__(self) -> None:
        # The fixed input scale folded into the first layer and the linear path, both applied
        # by one product: (I, H + D). C-contiguous, as the compiled step takes it: the fork
        # server makes it once and every agent forked from it reads the same pages (a copy
        # made in each agent would be a hundred copies in the caches of a 100-robot swarm).
        self._w_in = np.ascontiguousarray(
            np.concatenate([self.w1, self.w_lin]).T / self.in_scale[:, None]
        )
        self._w2_t = np.ascontiguousarray(self.w2.T)  # (H, D)
        self._hidden = self.w1.shape[0]

    def act(self, z: np.ndarray) -> np.ndarray:
        """Numpy forward pass, float64: z (..., I) -> clipped u (..., D)."""
        y = z @ self._w_in
        h = np.tanh(y[..., : self._hidden] + self.b1)
        u = h @ self._w2_t + self.b2 + y[..., self._hidden :]
        return np.clip(u, -self.manifest.a_max, self.manifest.a_max)

    def act_into(self, z: np.ndarray, work: dict[str, np.ndarray]) -> np.ndarray:
        """The same as `act` for a big batch z (M, I), in reused buffers (`work`, filled on the
        first call): fresh multi-megabyte temporaries page-fault on every call, which made the
        batched simulator's forward pass three times slower. Returns work's own (M, D) array."""
        m = len(z)
        if work.get("y") is None or len(work["y"]) != m or work["y"].dtype != z.dtype:
            work["y"] = np.empty((m, self._w_in.shape[1]), z.dtype)
            work["h"] = np.empty((m, self._hidden), z.dtype)
            work["u"] = np.empty((m, self.w2.shape[0]), z.dtype)
            # The weights in z's precision (float32 batches run in float32 throughout).
            work["weights"] = tuple(
                np.ascontiguousarray(a, z.dtype) for a in (self._w_in, self.b1, self._w2_t, self.b2)
            )
        y, h, u = work["y"], work["h"], work["u"]
        w_in, b1, w2_t, b2 = work["weights"]
        np.matmul(z, w_in, out=y)
        np.add(y[:, : self._hidden], b1, out=h)
        np.tanh(h, out=h)
        np.matmul(h, w2_t, out=u)
        u += b2
        u += y[:, self._hidden :]
        return np.clip(u, -self.manifest.a_max, self.manifest.a_max, out=u)

    def act_torch(self, z: np.ndarray) -> np.ndarray:
        """The same through the TorchScript module (the artifact itself)."""
        with torch.inference_mode():
            return self.module(torch.from_numpy(np.ascontiguousarray(z))).numpy()


def load(path: str | Path, dim: int | None = None, exchanges: int | None = None) -> Policy:
    """Load a policy artifact; with dim given, refuse one trained on other features."""
    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"policy: {str(path)!r} is a directory, not a TorchScript file")
    if not path.is_file():
        raise ConfigError(f"policy: no such file {str(path)!r}")
    extra = {MANIFEST_FILE: ""}
    try:
        with _quiet_jit():
            module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    except Exception as exc:  # torch raises RuntimeError or its own types for bad archives
        reason = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ConfigError(f"policy: {str(path)!r} is not a TorchScript file ({reason})") from None
    try:
        doc = json.loads(extra[MANIFEST_FILE])
        if doc.pop("schema") != MANIFEST_SCHEMA:
            raise ValueError("unknown manifest schema")
        manifest = Manifest(**doc)
    except (ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"policy: {str(path)!r} has no valid manifest ({exc})") from None
    if dim is not None:
        manifest.check(dim, exchanges)
    pol = _policy(module.double(), manifest)
    expected_inputs = n_inputs(manifest.dim, manifest.exchanges, manifest.group_relay)
    if pol.w1.shape[1] != expected_inputs or pol.w2.shape[0] != manifest.dim:
        raise ConfigError(
            f"policy: {str(path)!r} weights take {pol.w1.shape[1]} inputs and give "
            f"{pol.w2.shape[0]}, its manifest says {expected_inputs} and {manifest.dim}"
        )
    return pol


def shipped_path(dim: int) -> Path:
    """The trained policy that ships inside the package for dimension dim."""
    return Path(str(resources.files("agent") / "policies" / f"segregation_{dim}d.pt"))


def _policy(module: torch.nn.Module, manifest: Manifest) -> Policy:
    state = {k: v.detach().double().numpy().copy() for k, v in module.state_dict().items()}
    return Policy(
        module,
        manifest,
        state["in_scale"],
        state["hidden.weight"],
        state["hidden.bias"],
        state["out.weight"],
        state["out.bias"],
        state["linear.weight"],
    )


def from_module(model: Readout, manifest: Manifest) -> Policy:
    """A Policy over a live (training) model, without a file round trip."""
    with _quiet_jit():
        return _policy(torch.jit.script(model.eval()), manifest)

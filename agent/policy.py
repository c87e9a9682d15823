"""The GNN readout policy (SPEC e) and its artifact: TorchScript weights plus a JSON manifest.

u_i = clip(W₂·tanh(W₁·z_i + b₁) + b₂, ±a_max), z_i the flattened K+1 aggregation blocks. The
weights are shared by all robots. The artifact is one TorchScript file that carries its manifest
as an extra file (`manifest.json`). The loader checks the manifest against the features this
agent computes and refuses a mismatch with one clear line.
"""

from __future__ import annotations

import copy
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
        parity: torch.Tensor | None = None,
    ):
        super().__init__()
        # Odd: the answer is ½(g(z) − g(P·z)), P the point reflection r → −r of the inputs
        # (`parity`: −1 on every vector component, +1 on the scalars: group masses and the
        # setting). The expert's forces flip with the configuration, and so does an odd
        # policy's answer, exactly: a robot at rest that hears nobody gets zero, and two
        # robots that hear only each other get opposite answers. A plain network answers the
        # first with its biases and the second with a common part: the lone robot drives off
        # and the pair flies away together (benchmarks/aggregation_drift.py).
        self.odd = parity is not None
        self.register_buffer("parity", torch.ones(in_features) if parity is None else parity)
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
        u = self.out(torch.tanh(self.hidden(zs))) + self.linear(zs)
        if self.odd:
            zp = zs * self.parity
            u = 0.5 * (u - self.out(torch.tanh(self.hidden(zp))) - self.linear(zp))
        return u

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return torch.clamp(self.raw(z), -self.a_max, self.a_max)


def parity(dim: int, exchanges: int, group_relay: bool, setting_inputs: bool) -> np.ndarray:
    """How each policy input changes under the point reflection r → −r: −1 for a vector
    component (every feature block, the group relay's w·(c − r_i)), +1 for a scalar (the group
    relay's masses w, the setting)."""
    blocks = -np.ones((exchanges + 1) * n_features(dim))
    groups = -np.ones((exchanges * 2, dim + 1)) if group_relay else np.ones((0, dim + 1))
    groups[:, dim] = 1.0
    setting = np.ones(len(SETTING_INPUTS) if setting_inputs else 0)
    return np.concatenate([blocks, groups.reshape(-1), setting])


def n_inputs(dim: int, exchanges: int, group_relay: bool) -> int:
    """Policy inputs a robot computes: the K + 1 blocks of F features, plus the group relay's
    when used (not counting the setting, SETTING_INPUTS)."""
    return (exchanges + 1) * n_features(dim) + (
        n_group_inputs(dim, exchanges) if group_relay else 0
    )


# A policy with setting inputs takes the run's setting after the robot's own inputs, in this
# order [m]. They are the same for every robot and tick of a run, so `Policy.at` folds them
# into the first layer's bias and the output's once; what a robot computes is unchanged.
SETTING_INPUTS = ("radius_m", "d_same_m", "d_diff_m")


@dataclass(frozen=True)
class Setting:
    """What a run sets that a policy may take as input: R, d_AA, d_AB [m]."""

    radius_m: float
    d_same_m: float
    d_diff_m: float

    @classmethod
    def of(cls, scenario) -> Setting:
        return cls(scenario.radius_m, scenario.d_same_m, scenario.d_diff_m)

    def values(self) -> tuple[float, float, float]:
        return tuple(getattr(self, name) for name in SETTING_INPUTS)


def build(
    dim: int,
    exchanges: int = DEFAULT_EXCHANGES,
    a_max: float = 1.0,
    architecture: str = "mlp",
    hidden: int = HIDDEN,
    group_relay: bool = False,
    setting_inputs: bool = False,
    odd: bool = False,
) -> Readout:
    if architecture not in ARCHITECTURES:
        raise ConfigError(f"architecture: unknown {architecture!r} (choose from {ARCHITECTURES})")
    inputs = n_inputs(dim, exchanges, group_relay) + (len(SETTING_INPUTS) if setting_inputs else 0)
    sign = parity(dim, exchanges, group_relay, setting_inputs) if odd else None
    model = Readout(
        inputs,
        dim,
        hidden=hidden,
        a_max=a_max,
        parity=None if sign is None else torch.from_numpy(sign),
    )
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
    setting_inputs: bool = False  # takes the run's setting (SETTING_INPUTS) as inputs
    # The range of each setting (SETTING_INPUTS) it was trained over: {name: [lo, hi]}.
    trained_range: dict | None = None
    odd: bool = False  # its answer flips with the inputs under point reflection (Readout)

    def outside(self, setting: Setting) -> str | None:
        """One line saying which of the setting's values lie outside the trained range."""
        if not self.trained_range:
            return None
        off = [
            f"{name} {value:g} (trained {lo:g}..{hi:g})"
            for name, value in zip(SETTING_INPUTS, setting.values(), strict=True)
            if name in self.trained_range
            for lo, hi in [self.trained_range[name]]
            if not lo <= value <= hi
        ]
        if not off:
            return None
        held = "; its setting inputs are held to that range" if self.setting_inputs else ""
        return f"policy: this run's {', '.join(off)} lies outside what it was trained for{held}"

    def held(self, setting: Setting) -> np.ndarray:
        """The setting's values (SETTING_INPUTS order) held to the trained range."""
        values = np.array(setting.values(), dtype=float)
        for i, name in enumerate(SETTING_INPUTS):
            if self.trained_range and name in self.trained_range:
                values[i] = np.clip(values[i], *self.trained_range[name])
        return values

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
    # With setting inputs: their columns of the first layer and of the linear path, scaled,
    # (H + D, 3); b1 and b2 then hold the biases at `setting` (None until `at` gives one).
    w_setting: np.ndarray | None = None
    setting: Setting | None = None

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
        if self.setting is None:  # the biases without a setting: what `at` adds it to
            self._b1_base, self._b2_base = self.b1, self.b2

    def at(self, setting: Setting) -> Policy:
        """This policy for a run of this setting: itself if it takes no setting inputs or is
        already at it, else a copy whose biases hold the setting (its weights shared). Warns in
        one line when the setting lies outside the range the policy was trained for; the
        setting inputs are then held to that range (the features still use the run's own
        distances), since tanh units fed values they never saw in training answer anything."""
        if self.setting == setting:
            return self
        why = self.manifest.outside(setting)
        if why:
            warnings.warn(why, SettingWarning, stacklevel=2)
        if self.w_setting is None:
            return self
        folded = self.__dict__.setdefault("_folded", {})  # one copy per setting, shared
        if setting not in folded:
            folded[setting] = self._fold(setting)
        return folded[setting]

    def _fold(self, setting: Setting) -> Policy:
        fed = self.manifest.held(setting)
        shift = self.w_setting @ fed
        b1 = self._b1_base + shift[: self._hidden]
        b2 = self._b2_base + shift[self._hidden :]
        folded = copy.copy(self)
        folded.b1, folded.b2, folded.setting, folded._fed = b1, b2, setting, fed
        folded._folded = {}
        return folded

    def _ready(self) -> None:
        if self.w_setting is not None and self.setting is None:
            raise ConfigError("policy: it takes the run's setting (R, d_AA, d_AB); call at()")

    def act(self, z: np.ndarray) -> np.ndarray:
        """Numpy forward pass, float64: z (..., I) -> clipped u (..., D)."""
        self._ready()
        y = z @ self._w_in
        h = np.tanh(y[..., : self._hidden] + self.b1)
        u = h @ self._w2_t + self.b2 + y[..., self._hidden :]
        return np.clip(u, -self.manifest.a_max, self.manifest.a_max)

    def act_into(self, z: np.ndarray, work: dict[str, np.ndarray]) -> np.ndarray:
        """The same as `act` for a big batch z (M, I), in reused buffers (`work`, filled on the
        first call): fresh multi-megabyte temporaries page-fault on every call, which made the
        batched simulator's forward pass three times slower. Returns work's own (M, D) array."""
        self._ready()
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
        self._ready()
        z = np.ascontiguousarray(z)
        if self.setting is not None:  # the module takes the setting as its last inputs
            values = np.broadcast_to(self._fed, (*z.shape[:-1], len(SETTING_INPUTS)))
            z = np.concatenate([z, values], axis=-1)
        with torch.inference_mode():
            return self.module(torch.from_numpy(z)).numpy()


class SettingWarning(UserWarning):
    """A run's setting lies outside the range its policy was trained for."""


def load(
    path: str | Path,
    dim: int | None = None,
    exchanges: int | None = None,
    setting: Setting | None = None,
) -> Policy:
    """Load a policy artifact; with dim given, refuse one trained on other features; with a
    setting, the policy at it (`Policy.at`)."""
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
    expected_inputs = n_inputs(manifest.dim, manifest.exchanges, manifest.group_relay)
    expected_inputs += len(SETTING_INPUTS) if manifest.setting_inputs else 0
    state = module.state_dict()
    weights, outputs = state["hidden.weight"].shape, state["out.weight"].shape[0]
    if weights[1] != expected_inputs or outputs != manifest.dim:
        raise ConfigError(
            f"policy: {str(path)!r} weights take {weights[1]} inputs and give "
            f"{outputs}, its manifest says {expected_inputs} and {manifest.dim}"
        )
    if bool(getattr(module, "odd", False)) != manifest.odd:
        raise ConfigError(
            f"policy: {str(path)!r} manifest says odd {manifest.odd}, its module "
            f"{bool(getattr(module, 'odd', False))}"
        )
    pol = _policy(module.double(), manifest)
    return pol if setting is None else pol.at(setting)


def shipped_path(dim: int) -> Path:
    """The trained policy that ships inside the package for dimension dim."""
    return Path(str(resources.files("agent") / "policies" / f"segregation_{dim}d.pt"))


def _policy(module: torch.nn.Module, manifest: Manifest) -> Policy:
    state = {k: v.detach().double().numpy().copy() for k, v in module.state_dict().items()}
    scale, w1, w_lin = state["in_scale"], state["hidden.weight"], state["linear.weight"]
    b1, w2, b2 = state["hidden.bias"], state["out.weight"], state["out.bias"]
    if manifest.odd:
        # ½(g(z) − g(P·z)) is a plain readout of twice the hidden units: the second half
        # reads P·z, W2 halves with opposite signs, b2 cancels, the linear path keeps its
        # vector columns (P = −1) and its scalar ones cancel.
        sign = state["parity"] * np.ones_like(scale)
        w1 = np.concatenate([w1, w1 * sign])
        b1 = np.concatenate([b1, b1])
        w2 = 0.5 * np.concatenate([w2, -w2], axis=1)
        b2 = np.zeros_like(b2)
        w_lin = 0.5 * w_lin * (1.0 - sign)
    w_setting = None
    if manifest.setting_inputs:  # the setting's columns apart, to fold into the biases
        s = len(SETTING_INPUTS)
        w_setting = np.concatenate([w1[:, -s:], w_lin[:, -s:]]) / scale[-s:]
        scale, w1, w_lin = scale[:-s], w1[:, :-s], w_lin[:, :-s]
    return Policy(module, manifest, scale, w1, b1, w2, b2, w_lin, w_setting)


def from_module(model: Readout, manifest: Manifest) -> Policy:
    """A Policy over a live (training) model, without a file round trip."""
    with _quiet_jit():
        return _policy(torch.jit.script(model.eval()), manifest)

"""CLGo (Liu et al., AAAI 2022): stage 1 predicts the camera pose (+ auxiliary 3D lanes) from the
frame; IPM warps the frame to a top view with a pose; stage 2 predicts 3D lanes from the top view.

Lane parametrisation per query: ``X(Y) = sum_r a_r y^r``, ``Z(Y) = sum_r b_r y^r`` with the
normalised ``y = Y / Y_SCALE`` (r = 0..3), bounds ``t1 <= t2`` (normalised), and a lane logit.
:func:`lane_points` evaluates them; :meth:`LaneOutput.coefficients_metric` gives the coefficients
for ``Y`` in metres.
"""
from __future__ import annotations

from dataclasses import dataclass, asdict, field, fields

import torch
from torch import nn

from clgo_env import geometry

from .backbone import Backbone
from .lanes import BOUND_MAX, X_SCALE, Y_SCALE  # noqa: F401  (the lane parametrisation)
from .transformer import FCHead, LaneTransformer

H_RANGE = (1.0, 2.2)  # [m] output range of the height head
PITCH_RANGE = (-0.1745, 0.3491)  # [rad] (-10 deg, 20 deg) output range of the pitch head


@dataclass(frozen=True)
class CLGoConfig:
    image_size: tuple[int, int] = geometry.DEFAULT_SIZE  # (H, W)
    top_size: tuple[int, int] = (208, 108)
    x_range: tuple[float, float] = (-10.0, 10.0)
    y_range: tuple[float, float] = (1.0, 101.0)
    channels: tuple[int, ...] = (16, 32, 64, 128)
    blocks: tuple[int, ...] = (1, 2, 2, 2)
    d_model: int = 32
    nhead: int = 2
    dim_ff: int = 128
    enc_layers: int = 2
    dec_layers: int = 2
    n_queries: int = 7
    degree: int = 3
    head: str = "transformer"  # transformer | fc   (the paper's head ablation)
    ipm_on: str = "image"  # image | features       (the paper's "Feat." variant shares the backbone)
    # --- recipe-level architecture knobs; the defaults are the paper's (DETR's) exact variant ---
    dropout: float = 0.1  # transformer dropout
    norm_first: bool = False  # pre-norm transformer layers (+ a final norm) instead of DETR's post-norm
    query_anchors: bool = False  # per-query X offsets spread across the road, added to a_0 (anchor-like)
    top_stride: int = 32  # stage 2's backbone stride on the top view (16: 13x7 tokens instead of 7x4)
    poly_basis: str = "monomial"  # monomial | legendre: the basis the head's outputs are in (same cubics)
    pose_rows: bool = False  # refine the pose from a row profile of stride-16 features (PoseRows)
    # --- how the detector runs these weights by default (no part of the network) ---
    mirror_tta: bool = False  # also run stage 2 on the mirrored frame (perception/clgo/tta.py): for mirror-trained weights

    @classmethod
    def paper(cls) -> "CLGoConfig":
        """The paper's variant (DETR-style transformer, dropout 0.1, post-norm, free queries)."""
        return cls()

    @classmethod
    def recommended(cls) -> "CLGoConfig":
        """What this project trains: the knobs chosen by the A/Bs in docs/training.md."""
        return cls(dropout=0.0, query_anchors=True, poly_basis="legendre")

    def __post_init__(self):
        if self.head not in ("transformer", "fc"):
            raise ValueError(f"head must be 'transformer' or 'fc', got {self.head!r}")
        if self.poly_basis not in ("monomial", "legendre"):
            raise ValueError(f"poly_basis must be 'monomial' or 'legendre', got {self.poly_basis!r}")
        if self.ipm_on not in ("image", "features"):
            raise ValueError(f"ipm_on must be 'image' or 'features', got {self.ipm_on!r}")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "CLGoConfig":
        """From a saved config (JSON lists back to tuples); fields it lacks take their (paper) default,
        as a checkpoint written before the field existed was trained with it."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown CLGo config field(s) {', '.join(unknown)} (a newer version's checkpoint?)")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    @property
    def intrinsics(self) -> geometry.Intrinsics:
        return geometry.Intrinsics.apollo(*self.image_size)

    @property
    def top_view(self) -> geometry.TopView:
        return geometry.TopView(self.x_range, self.y_range, *self.top_size)


@dataclass
class LaneOutput:
    logits: torch.Tensor  # [B, M, 2] (no-lane, lane)
    x_coef: torch.Tensor  # [B, M, R+1] (normalised units)
    z_coef: torch.Tensor  # [B, M, R+1]
    bounds: torch.Tensor  # [B, M, 2] normalised (t1, t2)
    aux: list["LaneOutput"] = field(default_factory=list)  # earlier decoder layers (training only)
    bound_logits: torch.Tensor | None = None  # [B, M, 2] pre-squash (t1, t2): bounds = sigmoid * BOUND_MAX

    @property
    def prob(self) -> torch.Tensor:
        return self.logits.softmax(-1)[..., 1]

    def coefficients_metric(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Coefficients ``a_r``, ``b_r`` of ``X(Y), Z(Y)`` for ``Y`` in metres ``[B, M, R+1]``."""
        r = torch.arange(self.x_coef.shape[-1], device=self.x_coef.device, dtype=self.x_coef.dtype)
        s = Y_SCALE ** -r
        return self.x_coef * X_SCALE * s, self.z_coef * s


def lane_points(out: LaneOutput, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """X and Z [m] of every query at ``Y`` [m]: ``y [K]`` or ``[B, M, K]`` -> ``[B, M, K]`` each."""
    yn = y / Y_SCALE
    R = out.x_coef.shape[-1]
    powers = torch.stack([yn ** r for r in range(R)], dim=-1)  # [..., K, R]
    if powers.dim() == 2:
        powers = powers[None, None]
    X = (powers * out.x_coef[..., None, :]).sum(-1) * X_SCALE
    Z = (powers * out.z_coef[..., None, :]).sum(-1)
    return X, Z


def legendre_to_monomial(degree: int) -> torch.Tensor:
    """``[R+1, R+1]`` matrix ``M``: Legendre coefficients on ``y in [0, 1]`` (shifted polynomials
    ``P_k(2y - 1)``) times ``M`` are the monomial coefficients of the same polynomial in ``y``."""
    import numpy as np

    rows = [np.polynomial.Legendre.basis(k, domain=[0, 1]).convert(kind=np.polynomial.Polynomial).coef
            for k in range(degree + 1)]
    return torch.tensor(np.array([np.pad(r, (0, degree + 1 - len(r))) for r in rows]), dtype=torch.float32)


class LaneHead(nn.Module):
    """Decoded queries ``[..., M, d]`` -> :class:`LaneOutput`. With ``n_anchors``, query ``m`` adds a
    learned lateral offset to its ``a_0``, initialised evenly across ``x_range`` (anchor-like), so
    that the queries start spread over the road instead of all at X = 0.

    ``basis="legendre"``: the regression outputs are coefficients of shifted Legendre polynomials
    (orthogonal on the Y range), converted to monomials. The cubics are the same, but a loss over
    Y samples is far better conditioned in that basis than in ``1, y, y^2, y^3`` (whose Gram matrix
    on [0, 1] has a condition number of ~1e4), so the head converges much faster."""

    def __init__(self, d: int, degree: int, n_anchors: int = 0, x_range: tuple[float, float] = (-10.0, 10.0),
                 basis: str = "monomial"):
        super().__init__()
        if basis == "legendre":
            self.register_buffer("to_monomial", legendre_to_monomial(degree), persistent=False)
        else:
            self.to_monomial = None
        self.cls = nn.Linear(d, 2)
        self.reg = nn.Sequential(nn.Linear(d, d), nn.ReLU(inplace=True), nn.Linear(d, d), nn.ReLU(inplace=True),
                                 nn.Linear(d, 2 * (degree + 1) + 2))
        self.degree = degree
        self.x_anchor = None
        if n_anchors:
            half = (x_range[1] - x_range[0]) / 2 * (1 - 1 / n_anchors)
            centre = (x_range[0] + x_range[1]) / 2
            self.x_anchor = nn.Parameter(torch.linspace(centre - half, centre + half, n_anchors) / X_SCALE)

    def forward(self, q: torch.Tensor) -> LaneOutput:
        r = self.reg(q)
        n = self.degree + 1
        z = r[..., 2 * n:]  # the sigmoid is monotonic: sorting the logits sorts the bounds
        bound_logits = torch.stack([torch.minimum(z[..., 0], z[..., 1]), torch.maximum(z[..., 0], z[..., 1])], -1)
        bounds = torch.sigmoid(bound_logits) * BOUND_MAX
        x_coef, z_coef = r[..., :n], r[..., n:2 * n]
        if self.x_anchor is not None:
            x_coef = torch.cat([x_coef[..., :1] + self.x_anchor[:, None], x_coef[..., 1:]], -1)
        if self.to_monomial is not None:
            x_coef, z_coef = x_coef @ self.to_monomial, z_coef @ self.to_monomial
        return LaneOutput(self.cls(q), x_coef, z_coef, bounds, bound_logits=bound_logits)


class PoseHead(nn.Module):
    """Pooled encoder tokens -> (h [m], phi [rad]), each squashed into its physical range."""

    def __init__(self, d: int):
        super().__init__()
        self.mlp = nn.Sequential(nn.Linear(d, d), nn.ReLU(inplace=True), nn.Linear(d, d), nn.ReLU(inplace=True),
                                 nn.Linear(d, 2))

    def forward(self, q: torch.Tensor, correction: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """``correction [B, 2]`` (PoseRows'): added before the squash."""
        z = self.mlp(q)
        o = torch.sigmoid(z if correction is None else z + correction)
        h = H_RANGE[0] + (H_RANGE[1] - H_RANGE[0]) * o[..., 0]
        phi = PITCH_RANGE[0] + (PITCH_RANGE[1] - PITCH_RANGE[0]) * o[..., 1]
        return h, phi


class PoseRows(nn.Module):
    """A finer look at the pose: stride-16 backbone features, reduced to ``c`` channels and averaged
    over the image width, give one profile per image row band (the horizon and the lanes' vanishing
    point are row positions: a 0.2 deg pitch moves them ~2 px, 1/16 of a stride-32 token). With the
    pose query, the profile makes a correction to the pose head's pre-squash outputs. The last
    layer starts at zero, so a model initialised from weights without this branch computes what
    they did."""

    def __init__(self, cin: int, rows: int, d: int, c: int = 16, hidden: int = 64):
        super().__init__()
        self.reduce = nn.Sequential(nn.Conv2d(cin, c, 1), nn.ReLU(inplace=True))
        self.mlp = nn.Sequential(nn.Linear(c * rows + d, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 2))
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)

    def forward(self, mid: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        profile = self.reduce(mid.float()).mean(dim=3).flatten(1)  # [B, c * rows]; fp32 like the heads
        return self.mlp(torch.cat([profile, q], dim=1))


class Stage(nn.Module):
    """Backbone (optional) + transformer (or FC) + lane head (+ pose head for stage 1).

    With a pose head, one extra decoder query is reserved for the pose."""

    def __init__(self, cfg: CLGoConfig, with_pose: bool, backbone: bool = True, stride: int = 32):
        super().__init__()
        self.backbone = Backbone(cfg.channels, cfg.blocks, stride) if backbone else None
        cin = cfg.channels[-1]
        nq = cfg.n_queries + (1 if with_pose else 0)
        if cfg.head == "transformer":
            self.body = LaneTransformer(cin, cfg.d_model, cfg.nhead, cfg.dim_ff, cfg.enc_layers, cfg.dec_layers, nq,
                                        dropout=cfg.dropout, norm_first=cfg.norm_first)
        else:
            self.body = FCHead(cin, cfg.d_model, nq)
        self.lanes = LaneHead(cfg.d_model, cfg.degree, cfg.n_queries if cfg.query_anchors else 0, cfg.x_range,
                              cfg.poly_basis)
        self.pose = PoseHead(cfg.d_model) if with_pose else None
        self.pose_rows = None
        if with_pose and cfg.pose_rows and backbone:
            rows = -(-cfg.image_size[0] // 16)  # the stride-16 map's height (ceil: padded convolutions)
            self.pose_rows = PoseRows(cfg.channels[-2], rows, cfg.d_model)
        self.n_queries = cfg.n_queries

    def forward(self, x: torch.Tensor, features: torch.Tensor | None = None, aux: bool = False):
        """``aux``: also decode every earlier decoder layer (DETR's auxiliary losses)."""
        mid = None
        if features is not None:
            feat = features
        elif self.pose_rows is not None:
            feat, mid = self.backbone(x, tap=True)
        else:
            feat = self.backbone(x)
        if aux and isinstance(self.body, LaneTransformer):
            layers = self.body(feat, all_layers=True)
            q = layers[-1]
            with torch.autocast(q.device.type, enabled=False):
                extra = [self.lanes(t[:, : self.n_queries].float()) for t in layers[:-1]]
        else:
            q, extra = self.body(feat), []
        # the heads run in fp32 even under autocast: a bf16 regression output would quantise the
        # pitch to ~0.1 deg and the lanes to centimetres
        with torch.autocast(q.device.type, enabled=False):
            q = q.float()
            lanes = self.lanes(q[:, : self.n_queries])
            lanes.aux = extra
            pose = None
            if self.pose is not None:
                qp = q[:, self.n_queries]
                pose = self.pose(qp, self.pose_rows(mid, qp) if mid is not None else None)
        return lanes, pose, feat


@dataclass
class CLGoOutput:
    stage1: LaneOutput
    height: torch.Tensor  # [B] m
    pitch: torch.Tensor  # [B] rad
    stage2: LaneOutput | None
    top_view: torch.Tensor | None  # [B, 3, 208, 108] the IPM stage 2 saw (image variant)
    features: torch.Tensor | None = None  # stage 1's backbone features (what the "features" variant warps)


class CLGo(nn.Module):
    """``forward(images [B,3,H,W] float in [0,1]-normalised, pose=None)``.

    Stage 2 runs on the IPM made with ``pose = (h [B], phi [B])`` when given (the ``gt``,
    ``fixed`` or ``tracked`` sources), else with stage 1's own estimate (``predicted``)."""

    MEAN = (0.45, 0.45, 0.45)
    STD = (0.25, 0.25, 0.25)

    def __init__(self, cfg: CLGoConfig = CLGoConfig()):
        super().__init__()
        self.cfg = cfg
        self.K = cfg.intrinsics
        self.top = cfg.top_view
        self.stage1 = Stage(cfg, with_pose=True)
        self.stage2 = Stage(cfg, with_pose=False, backbone=(cfg.ipm_on == "image"), stride=cfg.top_stride)
        self.register_buffer("mean", torch.tensor(self.MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(self.STD).view(1, 3, 1, 1), persistent=False)

    def for_inference(self, layout: str = "fused-cl") -> "CLGo":
        """This model (eval mode) in an inference layout, in place: ``"fp32"`` as trained,
        ``"channels-last"`` (NHWC convolutions), or ``"fused-cl"`` (batch norms folded into the
        convolutions, then channels-last: the fastest on the CPU, see benchmarks/clgo_speed.py).
        A fused model cannot be trained further."""
        if layout not in INFERENCE_LAYOUTS:
            raise ValueError(f"layout must be one of {', '.join(INFERENCE_LAYOUTS)}, got {layout!r}")
        self.eval()
        if layout == "fused-cl":
            for stage in (self.stage1, self.stage2):
                if stage.backbone is not None:
                    stage.backbone.fuse_batchnorm()
        if layout in ("channels-last", "fused-cl"):
            self.to(memory_format=torch.channels_last)
        return self

    @property
    def channels_last(self) -> bool:
        """Whether stage 2's convolutions are laid out channels-last (``for_inference``, or
        ``.to(memory_format=torch.channels_last)`` as the trainer does)."""
        bb = self.stage2.backbone
        return bb is not None and bb.stem[0].weight.is_contiguous(memory_format=torch.channels_last)

    def normalise(self, images_uint8: torch.Tensor) -> torch.Tensor:
        """``[B, 3, H, W]`` uint8 -> normalised float."""
        return (images_uint8.float() / 255.0 - self.mean) / self.std

    def forward(self, images: torch.Tensor, pose: tuple[torch.Tensor, torch.Tensor] | None = None,
                run_stage2: bool = True, detach_pose: bool = False, aux: bool = False) -> CLGoOutput:
        """``detach_pose``: with stage 1's own pose, stop stage 2's gradient from reaching it.
        ``aux``: lane outputs carry every decoder layer's prediction (for the auxiliary losses)."""
        lanes1, (h, phi), feat = self.stage1(images, aux=aux)
        if not run_stage2:
            return CLGoOutput(lanes1, h, phi, None, None, feat)
        if pose is None:
            ph, pphi = (h.detach(), phi.detach()) if detach_pose else (h, phi)
        else:
            ph, pphi = pose
        lanes2, top = self.stage2_from(images, feat, ph, pphi, aux=aux)
        return CLGoOutput(lanes1, h, phi, lanes2, top, feat)

    def stage2_from(self, images: torch.Tensor, feat: torch.Tensor | None, h: torch.Tensor, phi: torch.Tensor,
                    aux: bool = False, x_shift: torch.Tensor | None = None) -> tuple[LaneOutput, torch.Tensor | None]:
        """Stage 2 on the IPM of pose ``(h, phi)``: of the normalised images (the paper's variant) or
        of stage 1's features ``feat`` (``ipm_on="features"``). Returns the lanes and the top view.
        ``x_shift [B]`` [m]: the top view's lateral shift (training augmentation, ``geometry.ipm_grid``)."""
        if self.cfg.ipm_on == "image":
            top = geometry.ipm_warp(images, h, phi, self.K, self.top, x_shift)
            if self.channels_last:  # grid_sample gives NCHW; the convolutions want what they were laid out for
                top = top.contiguous(memory_format=torch.channels_last)
            return self.stage2_lanes(top, aux=aux), top
        top_feat_view = geometry.TopView(self.top.x_range, self.top.y_range,
                                         max(1, self.top.height // 16), max(1, self.top.width // 16))
        lanes2, _, _ = self.stage2(None, features=geometry.ipm_warp(feat, h, phi, self.K, top_feat_view, x_shift), aux=aux)
        return lanes2, None

    def stage2_lanes(self, top: torch.Tensor, aux: bool = False) -> LaneOutput:
        """Stage 2 on a ready top view ``[B, 3, 208, 108]`` (normalised; image variant only)."""
        lanes2, _, _ = self.stage2(top, aux=aux)
        return lanes2


INFERENCE_LAYOUTS = ("fp32", "channels-last", "fused-cl")


def build(config: CLGoConfig | dict | None = None) -> CLGo:
    """A CLGo from a config (a :class:`CLGoConfig`, a saved config dict, or the recommended one)."""
    if isinstance(config, dict):
        config = CLGoConfig.from_dict(config)
    return CLGo(config or CLGoConfig.recommended())


def parse_config_value(key: str, text: str):
    """A ``CLGoConfig`` field's value from text (``--set key=value``), typed by its default."""
    f = {f.name: f for f in fields(CLGoConfig)}.get(key)
    if f is None:
        raise ValueError(f"{key!r} is not a CLGoConfig field ({', '.join(x.name for x in fields(CLGoConfig))})")
    default = f.default
    if isinstance(default, bool):
        if text.lower() not in ("true", "false", "1", "0"):
            raise ValueError(f"{key} must be true or false, got {text!r}")
        return text.lower() in ("true", "1")
    if isinstance(default, tuple):
        return tuple(int(v) for v in text.split(","))
    return type(default)(text)

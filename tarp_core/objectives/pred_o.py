"""Pred-O: stochastic video prediction, unsupervised, in two variants (`pred.rollout`).

"open-loop" (the default, the paper's code, PredictionMdl): from a context of C frame stacks
(pred.context, 1 as the code's) the model predicts the next h (pred.horizon) without seeing them.
The sampler gives the stacks x_0..x_{C+h-1} of steps t..t+C+h-1.

    posterior   q(z | x_0..x_{C+h-1})   one latent per sequence: an LSTM over a posterior encoder's
                                        embeddings of all stacks (an encoder of its own, the same
                                        architecture, as the code's q_enc), Gaussian on its last output
    prior       N(0, I)                 (the code's fixed prior)
    context     e_j = phi(x_j), j < C   the shared encoder, which sees only the context
    predictor   an LSTM cell on [e_hat, z]: the first C-1 steps read the context (e_0..e_{C-2}), then
                from e_hat = e_{C-1} each step's output is the next predicted embedding e_hat_i, fed
                back as the next input (open loop: no ground-truth frame after the context)
    decoder     e_hat_i -> the newest frame of x_{C-1+i}, with skips from x_{C-1} (`pred.skips`):
                "conv" (the code's): the shared encoder's conv maps of it, U-Net style;
                "latent": its embedding e_{C-1} beside e_hat_i

"teacher-forced" (tarp's earlier model, SVG-LP style, Denton & Fergus 2018; needs C = 1): from the
stacks x_0..x_h, e_i = phi(x_i) for every one, and for i = 1..h

    posterior   q(z_i | x_<=i)      an LSTM over e_1..e_h with a Gaussian head
    prior       p(z_i | x_<i)       an LSTM over e_0..e_{h-1} with a Gaussian head (learned prior)
    predictor   g_i = LSTM([e_{i-1}, z_i])   (z_i drawn from the posterior while training)
    decoder     [g_i, e_{i-1}] -> the newest frame of x_i (its older frames are already in x_{i-1}),
                e_{i-1} being SVG's skip from the last observed frame ("latent"; "conv" gives the
                decoder x_{i-1}'s conv maps instead)

so each LSTM runs once over the whole sequence, every input a ground-truth frame's.

Steps past the end of an episode are masked out. The KL weight has vae.py's two modes, `pred.beta_mode`:
"learned" (the default, the paper's code) reads the appendix's beta constraint as
`pred.target_kl` (50 on dmc, 5 on driving, 10 on Doom), the per-dimension mean KL(q || p) (over
the valid steps, or the sequences), with the loss `recon_mse + beta * kl_per_dim` and beta learned by
dual gradient descent toward the target (logged as pred/beta; `pred.beta_update` "log", fast enough
for the pretraining budget: kl_constraint.py); "fixed" is tarp's earlier reading, per
predicted frame `recon_mse + kl / (pred.beta * D)` with the KL summed over z and D the pixel
count. The shared encoder (on full frame stacks, as downstream RL feeds it) is the one transferred.

Metrics: pred/recon_mse (per pixel value), pred/kl (nats per step teacher-forced, per sequence
open-loop), pred/kl_per_dim, pred/beta (learned mode) and pred/recon_mse_copy_last, the error of
predicting each frame as a copy of the last frame the model saw (the previous frame teacher-forced,
the last context frame open-loop), the trivial baseline.
"""

from dataclasses import dataclass
from typing import ClassVar, Dict, NamedTuple, Tuple

import torch
from torch import nn

from tarp_core.errors import BadInput
from tarp_core.nets.decoder import ConvDecoder, pixel_mse
from tarp_core.nets.encoder import to_unit_range
from tarp_core.objectives.base import Objective
from tarp_core.hyperparameters import choice, count, declare, rate
from tarp_core.objectives.kl_constraint import KLArgs, KLWeight
from tarp_core.objectives.vae import LOG_VAR_RANGE, gaussian_kl, reparameterise


def gaussian_kl_between(mean_q, log_var_q, mean_p, log_var_p) -> torch.Tensor:
    """KL(N(mean_q, var_q) || N(mean_p, var_p)) of diagonal Gaussians, summed over the last dimension."""
    return 0.5 * (log_var_p - log_var_q + (log_var_q.exp() + (mean_q - mean_p).pow(2)) / log_var_p.exp()
                  - 1.0).sum(-1)


class GaussianLSTM(nn.Module):
    """An LSTM over a sequence `(B, T, in)` with a diagonal Gaussian `(mean, log_var)` per step."""

    def __init__(self, in_dim: int, hidden: int, out_dim: int):
        super().__init__()
        self.lstm = nn.LSTM(in_dim, hidden, batch_first=True)
        self.head = nn.Linear(hidden, 2 * out_dim)

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        h, _ = self.lstm(x)
        mean, log_var = self.head(h).chunk(2, -1)
        return mean, log_var.clamp(*LOG_VAR_RANGE)


class Rollout(NamedTuple):
    """One pass over a batch of sequences (h = horizon): the h predicted steps."""

    recon: torch.Tensor    # (B, h, C, H, W) predicted newest frames of the h predicted stacks, [-1, 1] scale
    target: torch.Tensor   # (B, h, C, H, W) the true ones
    previous: torch.Tensor # (B, h, C, H, W) the last frame seen before each (the copy-last baseline)
    kl: torch.Tensor       # (B, h) KL(posterior || prior) per step teacher-forced; (B,) per sequence open-loop
    state: torch.Tensor    # (B, h, state_dim) per predicted step: predictor outputs g_i teacher-forced,
                           # predicted embeddings e_hat_i open-loop (the reward heads' input)
    mask: torch.Tensor     # (B, h) 1 where the predicted frame exists in the episode
    kl_mask: torch.Tensor  # as kl: 1 where its step (or its sequence's first predicted step) exists


ROLLOUTS = ("open-loop", "teacher-forced")
SKIPS = ("conv", "latent")


@dataclass(frozen=True)
class PredOArgs(KLArgs):
    """pred-o's keys: the KL weight's (beta constraint 50 on dmc, as vae's; log-beta dual steps of 1e-3
    reach it within 20,000 steps) and the video model's."""

    PREFIX: ClassVar[str] = "pred."
    target_kl: float = declare(rate(50.0, "beta constraint: target per-dimension mean KL (learned mode)"))
    beta: float = declare(rate(50.0, "fixed mode only: KL summed over z weighted 1/beta against the summed "
                                     "pixel error"))
    beta_update: str = declare(choice("log", ("beta", "log"), "learned mode: d/d(log beta) of beta*(target-kl) "
                                                             "(beta) or of log beta*(target-kl) (log)"))
    beta_lr: float = declare(rate(1e-3, "learned mode: RAdam step of log beta"))
    rollout: str = declare(choice("open-loop", ROLLOUTS, "open-loop from a context (the paper's code) | "
                                                         "teacher-forced (tarp's earlier)"))
    context: int = declare(count(1, "open-loop: context frame stacks (the paper code's 1; 1 when teacher-forced)"))
    skips: str = declare(choice("conv", SKIPS, "decoder skips from the last frame seen: conv maps (the code's) | "
                                               "latent"))
    horizon: int = declare(count(6, "predicted future frames (dmc)"))
    z: int = declare(count(32, "stochastic latent (per step teacher-forced, per sequence open-loop)"))
    rnn_hidden: int = declare(count(256, "posterior, prior and predictor LSTMs"))


class PredO(Objective):
    name = "pred-o"
    requires = frozenset()
    image_keys = ()        # frames of a sequence must stay aligned: no random shift
    headline = "pred/recon_mse"
    Args = PredOArgs
    suite_defaults = {
        "driving": {"pred.target_kl": 5.0, "pred.beta": 5.0, "pred.horizon": 8},
        "doom": {"pred.target_kl": 10.0, "pred.beta": 10.0},
    }

    def __init__(self, config, info, encoder=None):
        super().__init__(config, info, encoder)
        args = self.args
        self.rollout_mode = args.rollout
        self.conv_skips = args.skips == "conv"
        self.context = args.context
        if self.rollout_mode == "teacher-forced" and self.context != 1:
            raise BadInput(f"pred.context must be 1 with teacher-forced rollouts, got {self.context}")
        self.horizon = args.horizon
        self.kl_weight = KLWeight(args)
        z_dim = self.z_dim = args.z
        self.rnn_hidden = args.rnn_hidden
        skip_dim = 0 if self.conv_skips else self.latent  # a latent skip enters beside the decoder's input
        if self.rollout_mode == "teacher-forced":
            self.posterior = GaussianLSTM(self.latent, self.rnn_hidden, z_dim)
            self.prior = GaussianLSTM(self.latent, self.rnn_hidden, z_dim)
            self.predictor = nn.LSTM(self.latent + z_dim, self.rnn_hidden, batch_first=True)
            self.state_dim = self.rnn_hidden
        else:
            self.posterior_encoder = type(self.encoder).from_spec(self.encoder.spec)  # never transferred
            self.posterior = GaussianLSTM(self.latent, self.rnn_hidden, z_dim)
            self.predictor = nn.LSTMCell(self.latent + z_dim, self.rnn_hidden)
            self.predicted = nn.Linear(self.rnn_hidden, self.latent)  # the next embedding e_hat
            self.state_dim = self.latent
        self.decoder = ConvDecoder(self.state_dim + skip_dim, info.channels, info.image_size, skips=self.conv_skips)

    @property
    def sample_kwargs(self):
        return {"horizon": self.context - 1 + self.horizon}

    def predicted_steps(self, seq: torch.Tensor) -> torch.Tensor:
        """The entries of a sampler sequence (mask_seq, reward_seq: (B, context - 1 + h)) that belong to
        the h predicted steps."""
        return seq[:, self.context - 1:]

    def rollout(self, batch: Dict[str, torch.Tensor], z=None) -> Rollout:
        """The pass `pred.rollout` names; `z` (teacher-forced (B, h, pred.z), open-loop (B, pred.z)), when
        given, stands for the posterior's sample (e.g. a draw from the prior)."""
        if self.rollout_mode == "teacher-forced":
            return self._teacher_forced(batch, z)
        return self._open_loop(batch, z)

    def _encode(self, x: torch.Tensor):
        """The shared encoder on frames in [-1, 1]: (embeddings, conv maps or None)."""
        if self.conv_skips:
            return self.encoder.encode_unit_with_maps(x)
        return self.encoder.encode_unit(x), None

    def _decode(self, state: torch.Tensor, last_e: torch.Tensor, last_maps) -> torch.Tensor:
        """(B, h, state_dim) -> (B, h, C, H, W) frames, with skips from the last frame seen before each step:
        its embedding `last_e` (B, h, latent) or its conv maps `last_maps` (each (B, h, ...))."""
        b, h = state.shape[:2]
        if self.conv_skips:
            skips = [m.flatten(0, 1).contiguous(memory_format=torch.channels_last) for m in last_maps]
            recon = self.decoder(state.flatten(0, 1), skips)
        else:
            recon = self.decoder(torch.cat([state, last_e], -1).flatten(0, 1))
        return recon.view(b, h, *recon.shape[1:])

    def _teacher_forced(self, batch, z=None) -> Rollout:
        seq = batch["obs_seq"]                                    # (B, h+1, stack*C, H, W) uint8
        b, steps = seq.shape[:2]
        x = to_unit_range(seq.flatten(0, 1))                      # converted once, channels-last float
        e, maps = self._encode(x)
        e = e.view(b, steps, -1)                                  # (B, h+1, latent)
        mean_q, log_var_q = self.posterior(e[:, 1:])
        mean_p, log_var_p = self.prior(e[:, :-1])
        if z is None:
            z = reparameterise(mean_q, log_var_q)
        g, _ = self.predictor(torch.cat([e[:, :-1], z], -1))      # (B, h, hidden)
        last_maps = None if maps is None else [m.unflatten(0, (b, steps))[:, :-1] for m in maps]
        recon = self._decode(g, e[:, :-1], last_maps)
        newest = x.unflatten(0, (b, steps))[:, :, -self.info.channels:]  # views of the encoder's input
        kl = gaussian_kl_between(mean_q, log_var_q, mean_p, log_var_p)
        mask = batch["mask_seq"]
        return Rollout(recon, newest[:, 1:], newest[:, :-1], kl, g, mask, mask)

    def _open_loop(self, batch, z=None) -> Rollout:
        seq = batch["obs_seq"]                                    # (B, context + h, stack*C, H, W) uint8
        b, steps = seq.shape[:2]
        c = self.context
        x = to_unit_range(seq.flatten(0, 1))                      # converted once, channels-last float
        frames = x.unflatten(0, (b, steps))
        # The posterior reads every stack through its own encoder; the shared one sees only the context.
        mean_q, log_var_q = self.posterior(self.posterior_encoder.encode_unit(x).view(b, steps, -1))
        mean_q, log_var_q = mean_q[:, -1], log_var_q[:, -1]
        if z is None:
            z = reparameterise(mean_q, log_var_q)
        e, maps = self._encode(frames[:, :c].flatten(0, 1))
        e = e.view(b, c, -1)                                      # (B, context, latent)
        hx = None
        for j in range(c - 1):                                    # the context's older stacks
            hx = self.predictor(torch.cat([e[:, j], z], -1), hx)
        e_hat, predicted = e[:, -1], []
        for _ in range(self.horizon):                             # then its own predictions, fed back
            hx = self.predictor(torch.cat([e_hat, z], -1), hx)
            e_hat = self.predicted(hx[0])
            predicted.append(e_hat)
        state = torch.stack(predicted, 1)                         # (B, h, latent)
        h = self.horizon
        last_maps = None if maps is None else [m.unflatten(0, (b, c))[:, -1:].expand(-1, h, -1, -1, -1)
                                               for m in maps]
        recon = self._decode(state, e[:, -1:].expand(-1, h, -1), last_maps)
        newest = frames[:, :, -self.info.channels:]               # views of the encoders' input
        mask = self.predicted_steps(batch["mask_seq"])
        return Rollout(recon, newest[:, c:], newest[:, c - 1:c].expand(-1, h, -1, -1, -1),
                       gaussian_kl(mean_q, log_var_q), state, mask, mask[:, 0])

    @staticmethod
    def masked_mean(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return (x * mask).sum() / mask.sum().clamp(min=1)

    @staticmethod
    def frame_mse(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        """Per-pixel squared error of (B, h, C, H, W) frames, per step: (B, h)."""
        return pixel_mse(a, b, reduction="none").mean((2, 3, 4))

    def video_loss(self, out: Rollout, batch) -> Tuple[torch.Tensor, Dict[str, float]]:
        mse = self.masked_mean(self.frame_mse(out.recon, out.target), out.mask)  # per pixel
        kl = self.masked_mean(out.kl, out.kl_mask)                              # per step or sequence
        loss = mse + self.kl_weight.weighted(kl, dims=self.z_dim, pixels=out.target[0, 0].numel())
        with torch.no_grad():
            copy_last = self.masked_mean(self.frame_mse(out.previous, out.target), out.mask)
        return loss, {"pred/recon_mse": mse.item(), "pred/kl": kl.item(),
                      "pred/recon_mse_copy_last": copy_last.item(), **self.kl_weight.metrics(kl.item(), self.z_dim)}

    def loss(self, batch):
        return self.video_loss(self.rollout(batch), batch)

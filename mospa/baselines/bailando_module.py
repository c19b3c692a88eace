"""Bailando (Siyao et al., CVPR 2022; REFERENCE 10) as a mospa baseline, in three stages.

Networks: :mod:`mospa.models.bailando`. Stages (``model.stages``, run in this order, each
with its own Adam optimiser; configs/model/bailando.yaml):

1. ``vqvae`` (lr 3e-5, Bailando's): the two body-half VQ-VAEs and the root-velocity head.
   Terms ``vq_rec``, ``vq_vel``, ``vq_acc`` (L1 of the half representations in metres, their
   frame differences and second differences; both halves averaged), ``vq_commit``
   (commitment, weighted 0.02 in configs/loss/bailando.yaml) and ``vq_root`` (L1 of the root
   head's root velocity, metres per frame). Bailando trains the root decoder in a second
   VQ run; here it is a head on the lower half's quantised latent trained alongside (its
   only gradient path into the shared encoder is this small term), so one stage suffices.
   The codebooks are updated by EMA inside ``stage_losses`` (train=True only, no grad) and
   live in buffers, so checkpoints resume exactly.
2. ``gpt`` (lr 3e-4): the VQ-VAE is frozen; its tokens of the clip teach the GPT by
   teacher forcing, ``gpt_ce`` = cross-entropy of the upper plus the lower half.
3. ``actor_critic`` (lr 1e-5): the GPT acts (``bailando.ac_sampling``: greedy, as Bailando
   does, or multinomial) on the batch's conditions, the tokens are decoded to joints, and
   each token i gets a reward r_i (below). With the critic head's values V_i (on detached
   base-GPT features), TD error delta_i = r_i + V_{i+1} - V_i (V_N = 0, no discount, V_{i+1}
   detached); ``ac_actor`` = mean(CE(tokens_i) x detached delta_i) (CE summed over the two
   halves), ``ac_critic`` = mean(delta_i^2). ``ac_reward`` (the mean reward) is logged for
   monitoring; it is not in loss.terms.

Reward per token of 8 frames (spatial audio has no music-beat annotation; mospa's
definition). r_i = reward_beat * beat_i + reward_face * face_i with

- beat_i = (m_i x d_i - 0.5) x 10 (Bailando's form): m_i = 1 when an audio beat falls in the
  token (the ``beats`` feature of either ear > 0.5; without it, peaks of the ``onset``
  feature above its clip mean + std; without either, the beat term is 0), d_i = 1 when a
  kinematic beat (local minimum of the Gaussian-smoothed, sigma ``beat_sigma``, mean joint
  speed of the decoded motion) falls in it;
- face_i = 5 x mean over the token's active frames of cos(decoded body facing, source
  direction), both horizontal; the world source direction is R_root(t) s_local(t) with the
  batch's (ground-truth) root rotation, since the SSL is given in the recorded character's
  frame; active = the ``active`` feature of either ear (or rms > 0.01; all frames without
  either); 0 for a token with no active frame.

Conditions: per token, the audio features (all configured parts) pooled over its 8 frames,
through LayerNorm and, with the pooled unit SSL direction, a Linear; plus a genre embedding
(model.use_ssl / model.use_genre). Generation: greedy from a learned BOS token (Bailando
starts from the ground-truth first token; mospa has no ground truth at test time), decoded
by the VQ-VAE decoders, root velocity from the root head integrated from ``root0`` (the mean
first-frame root position of the training windows, fitted in ``prepare_from_data``).

Output: Bailando makes joint positions only. The 300-d vector takes the decoded positions
as [0:75], their forward difference as [225:300], and [75:225] from the analytic IK of
``mospa.models.bailando.positions_to_rotations`` onto ``self.skeleton`` (exact FK for
positions with the skeleton's bone lengths; least squares otherwise; the twist about
single-child bones is not determined by positions and is taken near the parent's frame).
"""

from __future__ import annotations

from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from mospa.baselines.base import BaselineModule
from mospa.body.rotations import sixd_to_matrix
from mospa.data.audio import feature_dims, part_slices
from mospa.data.motion import ROOT_ROT, positions_from_vector
from mospa.models.bailando import (
    BailandoGPT,
    BailandoVQVAE,
    beat_reward,
    facing_reward,
    halves_to_positions,
    positions_to_halves,
    positions_to_vector,
    source_direction_world,
    td_losses,
    vq_reconstruction_terms,
)

VQ_TERMS = ("vq_rec", "vq_vel", "vq_acc", "vq_commit", "vq_root")
GPT_TERMS = ("gpt_ce",)
AC_TERMS = ("ac_actor", "ac_critic", "ac_reward")


class BailandoModule(BaselineModule):
    STAGES = ("vqvae", "gpt", "actor_critic")
    TERMS = VQ_TERMS + GPT_TERMS + AC_TERMS
    SUPPORTS_LONG = False

    def build(self) -> None:
        m, b = self.cfg.model, self.cfg.model.bailando
        self.down = int(b.downsample)
        if self.seq_len % self.down:
            raise ValueError(f"data.window={self.seq_len} must be a multiple of model.bailando.downsample={self.down}")
        if b.ac_sampling not in ("greedy", "multinomial"):
            raise ValueError(f"model.bailando.ac_sampling must be greedy or multinomial, got {b.ac_sampling!r}")
        self.net["vqvae"] = BailandoVQVAE(
            width=int(b.vq_width), codes=int(b.codebook_size), code_dim=int(b.code_dim),
            downsample=self.down, depth=int(b.vq_depth), decay=float(b.codebook_decay),
            root_width=int(b.root_width), threshold=float(b.dead_code_threshold),
        )
        self.net["gpt"] = BailandoGPT(
            audio_dim=self.audio_dim, codes=int(b.codebook_size), width=int(m.latent_dim),
            heads=int(m.num_heads), base_layers=int(b.base_layers), head_layers=int(b.head_layers),
            context=self.seq_len // self.down, dropout=float(m.dropout),
            use_ssl=bool(m.use_ssl), use_genre=bool(m.use_genre),
        )
        self.register_buffer("root0", self.skeleton.rest_like(torch.zeros(1))[0].float().clone())
        self._parts = list(self.cfg.data.feature_parts)

    # ------------------------------------------------------------ data
    @torch.no_grad()
    def prepare_from_data(self, motion: Tensor) -> None:
        joints = positions_from_vector(motion.float())
        up, low, root0 = positions_to_halves(joints)
        self.net["vqvae"].set_stats(up, low)
        self.root0.copy_(root0.mean(0))

    def _audio_columns(self, audio: Tensor, part: str) -> Tensor | None:
        """(B, T, ears) columns of a one-dim feature part, or None when not configured."""
        if part not in self._parts or audio.shape[-1] != feature_dims(self._parts):
            return None
        return torch.cat([audio[..., sl] for sl in part_slices(self._parts)[part]], dim=-1)

    def audio_beats(self, audio: Tensor) -> Tensor | None:
        """(B, T) bool audio beats (see the module docstring), or None."""
        beats = self._audio_columns(audio, "beats")
        if beats is not None:
            return beats.amax(-1) > 0.5
        onset = self._audio_columns(audio, "onset")
        if onset is None:
            return None
        o = onset.mean(-1)
        thr = o.mean(1, keepdim=True) + o.std(1, keepdim=True)
        peak = torch.zeros_like(o, dtype=torch.bool)
        peak[:, 1:-1] = (o[:, 1:-1] >= o[:, :-2]) & (o[:, 1:-1] > o[:, 2:])
        return peak & (o > thr)

    def audio_active(self, audio: Tensor) -> Tensor:
        active = self._audio_columns(audio, "active")
        if active is not None:
            return active.amax(-1) > 0.5
        rms = self._audio_columns(audio, "rms")
        if rms is not None:
            return rms.amax(-1) > 0.01
        return torch.ones(audio.shape[:2], dtype=torch.bool, device=audio.device)

    def rewards(self, joints: Tensor, batch: Mapping[str, Any]) -> Tensor:
        """Per-token reward (B, N) of decoded joints (B, T, 25, 3) for the batch's conditions."""
        b = self.cfg.model.bailando
        audio = batch["audio"].float()
        r = joints.new_zeros(joints.shape[0], joints.shape[1] // self.down)
        beats = self.audio_beats(audio)
        if beats is not None and float(b.reward_beat) != 0:
            r = r + float(b.reward_beat) * beat_reward(beats, joints, self.down, float(b.beat_sigma))
        if float(b.reward_face) != 0:
            root_rot = sixd_to_matrix(self.raw_motion(batch)[..., ROOT_ROT])
            src = source_direction_world(batch["ssl"].float(), root_rot)
            r = r + float(b.reward_face) * facing_reward(joints, src, self.audio_active(audio), self.down)
        return r

    # ------------------------------------------------------------ stages
    def stage_parameters(self, stage: str) -> list[nn.Parameter]:
        if stage == "vqvae":
            return list(self.net["vqvae"].parameters())
        if stage == "gpt":
            return self.net["gpt"].policy_parameters()
        if stage == "actor_critic":
            return list(self.net["gpt"].parameters())
        raise ValueError(f"unknown Bailando stage {stage!r}")

    def stage_losses(self, stage: str, batch: Mapping[str, Any], train: bool) -> dict[str, Tensor]:
        nets = self.nets_for(train)
        joints = positions_from_vector(self.raw_motion(batch))
        up, low, _ = positions_to_halves(joints)
        vq, gpt = nets["vqvae"], nets["gpt"]
        if stage == "vqvae":
            out = vq(up, low, update=train)
            tu, tl = vq_reconstruction_terms(out["upper"], up), vq_reconstruction_terms(out["lower"], low)
            return {
                "vq_rec": 0.5 * (tu["rec"] + tl["rec"]),
                "vq_vel": 0.5 * (tu["vel"] + tl["vel"]),
                "vq_acc": 0.5 * (tu["acc"] + tl["acc"]),
                "vq_commit": out["commit"],
                "vq_root": F.l1_loss(out["root_vel"], low[..., :3]),
            }
        music = gpt.music_tokens(batch["audio"].float(), batch["ssl"].float(), batch["genre"], self.down)
        if stage == "gpt":
            with torch.no_grad():
                iu, il = vq.encode(up, low)
            lu, ll, _ = gpt(gpt.shift(iu), gpt.shift(il), music)
            ce = F.cross_entropy(lu.flatten(0, 1), iu.flatten()) + F.cross_entropy(ll.flatten(0, 1), il.flatten())
            return {"gpt_ce": ce}
        if stage == "actor_critic":
            greedy = self.cfg.model.bailando.ac_sampling == "greedy"
            was = gpt.training
            gpt.eval()
            au, al = gpt.sample(music.detach(), greedy=greedy)
            gpt.train(was)
            with torch.no_grad():
                joints_gen = self.decode_tokens(au, al, vq)
                r = self.rewards(joints_gen, batch)
            lu, ll, v = gpt(gpt.shift(au), gpt.shift(al), music)
            ce = (F.cross_entropy(lu.transpose(1, 2), au, reduction="none")
                  + F.cross_entropy(ll.transpose(1, 2), al, reduction="none"))
            actor, critic, _ = td_losses(ce, v, r)
            return {"ac_actor": actor, "ac_critic": critic, "ac_reward": r.mean()}
        raise ValueError(f"unknown Bailando stage {stage!r}")

    # ------------------------------------------------------------ sampling
    def decode_tokens(self, idx_upper: Tensor, idx_lower: Tensor, vq: nn.Module | None = None) -> Tensor:
        """Tokens (B, N) x2 -> world joints (B, N * downsample, 25, 3)."""
        vq = vq if vq is not None else self.sampling_nets()["vqvae"]
        up, low, root_vel = vq.decode(idx_upper, idx_lower)
        root0 = self.root0.to(up.dtype).expand(up.shape[0], 3)
        return halves_to_positions(up, low, root0, root_vel)

    @torch.no_grad()
    def generate(self, cond_batch, generator=None, steps=None, guidance=None, sampler=None,
                 step_callback=None, noise=None) -> Tensor:
        """Greedy tokens from BOS, decoded, integrated and converted to (B, T, 300) metres.

        ``steps``, ``guidance``, ``sampler`` and ``noise`` are diffusion settings and are
        ignored; greedy decoding is deterministic, so is ``generator``.
        """
        nets = self.sampling_nets()
        audio, ssl = cond_batch["audio"].float(), cond_batch["ssl"].float()
        t = audio.shape[1]
        pad = (-t) % self.down
        if pad:  # repeat the last frame to whole tokens; cut afterwards
            audio = torch.cat((audio, audio[:, -1:].expand(-1, pad, -1)), dim=1)
            ssl = torch.cat((ssl, ssl[:, -1:].expand(-1, pad, -1)), dim=1)
        gpt = nets["gpt"]
        music = gpt.music_tokens(audio, ssl, cond_batch["genre"], self.down)
        iu, il = gpt.sample(music, greedy=True)
        joints = self.decode_tokens(iu, il, nets["vqvae"])[:, :t]
        return positions_to_vector(joints, self.skeleton, iters=int(self.cfg.model.bailando.ik_iters)).float()


__all__ = ["BailandoModule", "VQ_TERMS", "GPT_TERMS", "AC_TERMS"]

"""The augmented (information) state x_t of a delayed control loop."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase, unravel_key
from torchrl.data import Composite, Unbounded

from ._common import EnvStatefulTransform, bool_spec, check_action, feature_size, preceding_transforms
from torchrl_teleop._checks import check_int
from ._state import LazyBuffers
from .action_delay import ActionDelay
from .observation_delay import ObservationDelay


#: The denominators of the age feature (see :class:`AugmentState`).
AGE_SCALES = ("link", "history")


def window_layout(max_age: int, max_lag: int, history: int | None = None) -> tuple[int, int, int]:
    """``(K, required, A)`` of the augmented state on a link whose downlink ages
    reach ``max_age`` (d_o + xi_o) and whose uplink lags reach ``max_lag``
    (d_a + xi_a): the history K (``history``, else the required one), the required
    ``d_o + xi_o + d_a + xi_a`` and the age cap ``A = K - (d_a + xi_a)``. The one
    place that knows them (AugmentState, DelayConfig and the controllers read it).

        >>> window_layout(16, 16), window_layout(3, 3, history=10)
        ((32, 32, 16), (10, 6, 7))
    """
    required = max_age + max_lag
    K = required if history is None else history
    return K, required, K - max_lag


def augmented_width(obs_dim: int, history: int, act_dim: int) -> int:
    """The width of x_t: the observation, K commands and the age feature.

        >>> augmented_width(37, 64, 3)
        230
    """
    return obs_dim + history * act_dim + 1


class _AugmentBuffers(LazyBuffers):
    """AugmentState's per-env state: the action window ``hist`` ``(*B, 2K,
    *action)``, the ring of the last augmented states ``xring`` ``(R, *B,
    n_x)`` and the age-feature table, plus the positions ``hp``, ``xp``."""

    def __init__(self) -> None:
        super().__init__()
        self.refresh()

    def refresh(self) -> None:
        meta = self.meta
        self.allocated = "hp" in meta
        self.batch_shape = torch.Size(meta["batch_shape"]) if self.allocated else None
        # Ring slot views, made once (see DelayChannel).
        self.xslots = list(self._buffers["xring"].unbind(0)) if self.allocated else []


class AugmentState(EnvStatefulTransform):
    """Builds ``x_t = (o_t, a_{t-K}, ..., a_{t-1}, age feature)`` (Eq. 13).

    ``o_t`` is the held delayed observation, ``a_{t-K}..a_{t-1}`` the policy's
    last ``K`` actions (before ``t = 0`` the initial commands of the
    :class:`ActionDelay` before it, zeros without one) and the age feature
    ``min(z_t, A + 1) / (A + 1)`` with ``A = K - (d_a + xi_a)``: ``A`` is the
    largest age for which the window still holds every command that can have
    acted on the robot since the held state was measured, so the feature is
    in ``[0, 1]`` and reads ``1`` exactly when the held state is too old for
    the window (a long blackout); ``"augmented_age_clipped"`` flags those
    steps. Without an :class:`ObservationDelay` before it the age is 0.
    With ``age_scale="history"`` the feature is ``min(z_t, A + 1) / (K + 1)``
    instead: the same age gives the same feature on every link the window
    covers, which is what a policy meant to serve several links needs (with
    the default ``"link"`` the scale ``A + 1`` moves with the uplink lag).

    ``K`` (``history``) defaults to ``d_o + xi_o + d_a + xi_a`` from the
    :class:`ObservationDelay` and :class:`ActionDelay` before it in the same
    env (``K = d`` for constant delays, which makes ``x_t`` exact); a
    ``history`` shorter than that (:attr:`required_history`) raises a
    ValueError. A longer one is a first-class choice: a policy trained with
    ``history=10`` reads the same input on every link whose
    ``d_o + xi_o + d_a + xi_a <= 10``, so one policy can serve several delays
    (see :func:`torchrl_teleop.policies.check_policy_covers`).

    The siblings are found when the transform is attached (``set_container``)
    and found again whenever it is attached anew (a ``clone()`` on another env,
    of another batch size or delay); what it reads from them goes through
    their public API only (:meth:`ActionDelay.reserve_initial`,
    :meth:`ActionDelay.initial_commands`, :attr:`ActionDelay.constant_lag`,
    key names). Its window and ring are registered buffers (``state_dict()``,
    ``.to()``). An action of the wrong shape, NaN or infinite, raises a
    ValueError at the step rather than entering the history.

    It also writes, in ``"next"`` of robot step t, the augmented states of the
    decision ``j = t - applied_lag`` whose command the robot applied:
    ``"decision_augmented"`` = ``x_j`` and ``"decision_next_augmented"`` =
    ``x_{j+1}`` (``j = t`` without an ActionDelay). For rows of the initial
    fill (``j < 0``) both hold ``x_0`` and such rows are flagged invalid by
    ``("next", "applied_valid")``. To do so it keeps the last
    ``max_lag + 2`` augmented states of every env.

    It must come after the delay transforms in the chain: it takes the
    policy's action in its own inverse, which runs before (the inverse of)
    :class:`ActionDelay` swaps in the applied command.

    Args:
        history (int, optional): ``K``, the number of past actions in ``x_t``.

    Keyword Args:
        observation_keys (list of NestedKey, optional): the held observations
            (defaults to the ObservationDelay's out_keys, else
            ``["observation"]``), flattened and concatenated.
        action_key (NestedKey, optional): the policy's action key (defaults to
            the env's only action key).
        age_key (NestedKey, optional): the age key (defaults to the
            ObservationDelay's).
        age_scale (str, optional): the age feature's denominator: ``"link"``
            (default, ``A + 1``) or ``"history"`` (``K + 1``, independent of
            the link).
        out_key, decision_key, decision_next_key, clipped_key (NestedKey,
            optional): names of the written keys.
        reset_key (NestedKey, optional): the env's reset key, if several.
        forecast (callable, optional): a feature of x_t appended to it, for
            example :class:`~torchrl_teleop.modules.controllers.NominalForecast` (the
            nominal-model prediction of the current state, predictive BSAC's
            input): called on x_t (..., n_x), it returns (..., ``forecast.width``)
            values, and the written states are ``(x_t, forecast(x_t))``; the
            decision states carry the forecast of their own step. None: x_t alone.

    Examples:
        >>> import torch
        >>> from torchrl.envs import GymEnv, TransformedEnv, Compose
        >>> from torchrl_teleop.transforms import ObservationDelay, ActionDelay, AugmentState
        >>> env = TransformedEnv(
        ...     GymEnv("Pendulum-v1"),
        ...     Compose(ObservationDelay(1), ActionDelay(1), AugmentState()),
        ... )
        >>> td = env.rollout(4)
        >>> x = td["augmented"]  # 3 observed, a_{t-2}, a_{t-1}, age feature
        >>> x.shape
        torch.Size([4, 6])
        >>> a = td["action"].squeeze(-1)
        >>> torch.equal(x[2:, 3:5], torch.stack([a[:2], a[1:3]], -1))
        True
        >>> # the applied command of step t was chosen from x_{t-1}:
        >>> bool((td["next", "decision_augmented"][1:] == x[:-1]).all())
        True
    """

    def __init__(
        self,
        history: int | None = None,
        *,
        observation_keys=None,
        action_key=None,
        age_key=None,
        age_scale="link",
        out_key="augmented",
        decision_key="decision_augmented",
        decision_next_key="decision_next_augmented",
        clipped_key="augmented_age_clipped",
        reset_key=None,
        forecast=None,
    ):
        if history is not None:
            history = check_int("history", history)
        if age_scale not in AGE_SCALES:
            raise ValueError(f"age_scale={age_scale!r} is not supported; allowed values: {list(AGE_SCALES)}")
        super().__init__(reset_key=reset_key)
        self._history_arg = history
        self.age_scale = age_scale
        if observation_keys is not None:
            if isinstance(observation_keys, (str, tuple)):
                observation_keys = [observation_keys]
            observation_keys = [unravel_key(k) for k in observation_keys]
        self._obs_keys_arg = observation_keys
        self._action_key_arg = None if action_key is None else unravel_key(action_key)
        self._age_key_arg = None if age_key is None else unravel_key(age_key)
        self.out_key = unravel_key(out_key)
        self.decision_key = unravel_key(decision_key)
        self.decision_next_key = unravel_key(decision_next_key)
        self.clipped_key = unravel_key(clipped_key)
        if forecast is not None:
            width = getattr(forecast, "width", None)
            if not callable(forecast) or isinstance(width, bool) or not isinstance(width, int) or width < 1:
                raise TypeError(f"forecast={forecast!r} must be None or a callable with an integer attribute width "
                                ">= 1 (e.g. torchrl_teleop.modules.controllers.NominalForecast(delay))")
        self.forecast = forecast
        self._n_f = 0 if forecast is None else forecast.width
        self._resolved = False
        self._make_state()

    _teleop_role = "augment"

    def _make_state(self) -> None:
        self._state = _AugmentBuffers()

    # -------------------------------------------------------- configuration
    def _delays(self):
        """The last ObservationDelay and ActionDelay before this transform,
        the history length they require, and the history to use."""
        before = preceding_transforms(self)
        od = next((t for t in reversed(before) if isinstance(t, ObservationDelay)), None)
        ad = next((t for t in reversed(before) if isinstance(t, ActionDelay)), None)
        down = od.max_age if od is not None else 0
        up = ad.max_lag if ad is not None else 0
        history, required, age_cap = window_layout(down, up, self._history_arg)
        if history < required:
            raise ValueError(
                f"history={history} is too short for the delays before AugmentState: "
                f"the window must cover d_o + xi_o + d_a + xi_a = {down} + {up} = "
                f"{required} actions; pass history >= {required} (or None for {required})."
            )
        return od, ad, up, history, required, age_cap

    def set_container(self, container) -> None:
        # Attached to a new parent (a clone on another env, an append): the
        # siblings are found again and the state is sized at the next reset.
        self._resolved = False
        self._make_state()
        super().set_container(container)
        # Check the history as soon as the chain is known (TransformedEnv
        # attaches its Compose, which attaches this transform), not at the
        # first reset, and reserve the initial commands the window needs.
        _, ad, _, history, _, _ = self._delays()
        if ad is not None:
            ad.reserve_initial(history)

    @property
    def history(self) -> int:
        """K, the number of past actions in x_t (resolved from the chain)."""
        if not self._resolved:
            if self.__dict__.get("_container") is None:
                if self._history_arg is None:
                    raise RuntimeError("AugmentState(history=None) has no env to read delays from yet.")
                return self._history_arg
            self._resolve()
        return self._history

    @property
    def required_history(self) -> int:
        """The history the delays before this transform need,
        ``d_o + xi_o + d_a + xi_a``; :attr:`history` is at least this."""
        if not self._resolved:
            self._resolve()
        return self._required

    def _resolve(self) -> None:
        """Reads the delays of the transforms before this one (through their
        public attributes only)."""
        od, ad, up, history, required, age_cap = self._delays()
        # Plain references, not child modules: the siblings belong to the
        # env's Compose (a clone of this transform must not carry them along).
        self.__dict__["_od"], self.__dict__["_ad"] = od, ad
        self._history = history
        self._required = required
        self.max_lag = up
        self.age_cap = age_cap
        if self._obs_keys_arg is not None:
            self.observation_keys = self._obs_keys_arg
        elif od is not None:
            self.observation_keys = list(od.out_keys)
        else:
            self.observation_keys = ["observation"]
        self.age_key = self._age_key_arg or (od.age_key if od is not None else None)
        if self._action_key_arg is not None:
            self.action_key = self._action_key_arg
        elif ad is not None:
            self.action_key = ad.action_key
        else:
            keys = self.parent.action_keys
            if len(keys) != 1:
                raise ValueError(
                    f"AugmentState: the env has several action keys {keys}; pass action_key=."
                )
            self.action_key = keys[0]
        if ad is not None:
            ad.reserve_initial(history)
            self.lag_key = ad.lag_key
            self.valid_key = ad.valid_key
            # A constant uplink applies a_{t-d_a} (or c_{t-d_a}) at every step.
            self._const_lag = ad.constant_lag
            self._uplink_lossy = ad.lossy
        else:
            self.lag_key = self.valid_key = None
            self._const_lag = 0
            self._uplink_lossy = False
        self._resolved = True

    # ------------------------------------------------------------- stepping
    def _build(self, td: TensorDictBase, out: torch.Tensor | None = None):
        """x from the held observations and age in ``td`` and the current
        action window, written into ``out`` if given; also the clip flag."""
        st = self._state
        b = st._buffers
        B = st.batch_shape
        dtype = self._dtype
        parts = [td.get(k).reshape(*B, -1).to(dtype) for k in self.observation_keys]
        K = self._history
        if K:
            window = b["hist"].narrow(len(B), st.meta["hp"], K)
            parts.append(window.reshape(*B, -1).to(dtype))
        if self.age_key is not None:
            age = td.get(self.age_key)
            clipped = age > self.age_cap
            # A lookup table of the features of ages 0..A+1 (clipped beyond).
            parts.append(b["age_table"][age.clamp_max(self.age_cap + 1)])
        else:
            device = b["xring"].device
            clipped = torch.zeros((*B, 1), dtype=torch.bool, device=device)
            parts.append(torch.zeros((*B, 1), dtype=dtype, device=device))
        if self.forecast is not None:
            x = torch.cat(parts, -1)
            x = torch.cat([x, self.forecast(x).to(dtype)], -1)
            if out is None:
                return x, clipped
            out.copy_(x)
            return out, clipped
        if out is None:
            return torch.cat(parts, -1), clipped
        torch.cat(parts, -1, out=out)
        return out, clipped

    def _allocate(self, batch_shape, device) -> None:
        B = torch.Size(batch_shape)
        st = self._state
        st.clear()
        K = self._history
        st.set_buffer(
            "hist", torch.zeros((*B, 2 * K, *self._action_shape), dtype=self._action_dtype, device=device)
        )
        R = self.max_lag + 2
        # (R, *B, n_x): a slot is contiguous, so x is built in place.
        st.set_buffer("xring", torch.zeros((R, *B, self._n_x + self._n_f), dtype=self._dtype, device=device))
        A = self.age_cap
        scale = A + 1 if self.age_scale == "link" else self._history + 1
        st.set_buffer("age_table", torch.arange(A + 2, dtype=self._dtype, device=device).div_(scale))
        st.meta = {"batch_shape": tuple(B), "hp": 0, "xp": 0, "got_action": False}
        st.refresh()

    def _reset(
        self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase
    ) -> TensorDictBase:
        st = self._state
        if not st.allocated:
            self._ensure_specs()
        if not self._resolved:
            self._resolve()
        batch_size = tensordict_reset.batch_size
        mask = self._reset_mask(tensordict, batch_size)
        if not st.allocated or st.batch_shape != batch_size:
            self._allocate(batch_size, tensordict_reset.device)
            mask = None
        b = st._buffers
        hist = b["hist"]
        bd = len(batch_size)
        K = self._history
        if K:
            ad = self._ad
            if ad is not None:
                init = ad.initial_commands(K).to(self._action_dtype)
            else:
                init = torch.zeros_like(hist.narrow(bd, 0, K))
            # Slot hp + i holds a_{t-K+i}; slots s and s + K mirror each
            # other so that the window is always one contiguous slice.
            rolled = torch.roll(init, shifts=st.meta["hp"], dims=bd)
            new = torch.cat([rolled, rolled], bd)
            if mask is None:
                hist.copy_(new)
            else:
                m = mask.view(*mask.shape, *([1] * (new.ndim - bd)))
                hist.copy_(torch.where(m, new, hist))
        x0, clipped = self._build(tensordict_reset)
        # Every slot of the ring holds x_0, which is what the decisions
        # "before the episode" (the initial fill) read.
        xring = b["xring"]
        if mask is None:
            xring.copy_(x0.expand_as(xring))
        else:
            m = mask.unsqueeze(-1)
            xring.copy_(torch.where(m, x0, xring))
        st.meta["got_action"] = False
        tensordict_reset.set(self.out_key, x0)
        tensordict_reset.set(self.clipped_key, clipped)
        tensordict_reset.set(self.decision_key, x0.clone())
        tensordict_reset.set(self.decision_next_key, x0.clone())
        return tensordict_reset

    @torch.no_grad()
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        st = self._state
        if not st.allocated:
            raise self._not_ready()
        K = self._history
        meta = st.meta
        # The policy's own a_t: inverses run last-first, so no ActionDelay
        # before this transform has swapped it yet.
        a = tensordict.get(self.action_key)
        check_action("AugmentState", self.action_key, a, (*st.batch_shape, *self._action_shape))
        if K:
            hist = st._buffers["hist"]
            bd = len(st.batch_shape)
            hp = meta["hp"]
            hist.select(bd, hp).copy_(a)
            hist.select(bd, hp + K).copy_(a)
            meta["hp"] = (hp + 1) % K
        meta["got_action"] = True
        return tensordict

    def _step(
        self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
    ) -> TensorDictBase:
        st = self._state
        meta = st.meta
        if not meta.get("got_action"):
            raise self._not_ready()
        meta["got_action"] = False
        xslots = st.xslots
        R = len(xslots)
        xp = meta["xp"] = (meta["xp"] + 1) % R
        slot, clipped = self._build(next_tensordict, out=xslots[xp])
        # x_{t+1} sits at xp, so x_j = x_{t - lag} at xp - 1 - lag.
        if self._const_lag is not None:
            lag = self._const_lag
            x_j = xslots[(xp - 1 - lag) % R].clone()
            x_j1 = xslots[(xp - lag) % R].clone()
        else:
            xring = st._buffers["xring"]
            lag = next_tensordict.get(self.lag_key)
            if self._uplink_lossy:
                # A command held longer than the ring reaches (lost packets)
                # has no decision state to pair with: not a training tuple.
                valid = next_tensordict.get(self.valid_key) & (lag <= self.max_lag)
                next_tensordict.set(self.valid_key, valid)
                lag = lag.clamp_max(self.max_lag)
            idx = (xp - 1 - lag).remainder_(R).unsqueeze(0)
            x_j = torch.take_along_dim(xring, idx, dim=0)[0]
            x_j1 = torch.take_along_dim(xring, idx.add_(1).remainder_(R), dim=0)[0]
        next_tensordict.set(self.out_key, slot.clone())
        next_tensordict.set(self.clipped_key, clipped)
        next_tensordict.set(self.decision_key, x_j)
        next_tensordict.set(self.decision_next_key, x_j1)
        return next_tensordict

    # ---------------------------------------------------------------- specs
    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        if not self._resolved:
            self._resolve()
        parent = self.parent
        batch_shape = parent.batch_size
        bd = len(batch_shape)
        device = observation_spec.device
        n = 0
        dtype = None
        for key in self.observation_keys:
            try:
                spec = observation_spec[key]
            except KeyError:
                raise KeyError(
                    f"AugmentState observation key {key!r} is not an observation of the "
                    f"env ({list(observation_spec.keys(True, True))}); pass observation_keys=."
                ) from None
            n += feature_size(spec.shape, bd)
            dtype = spec.dtype if dtype is None else torch.promote_types(dtype, spec.dtype)
        aspec = parent.full_action_spec[self.action_key]
        self._action_shape = aspec.shape[bd:]
        self._action_dtype = aspec.dtype
        n_act = feature_size(aspec.shape, bd)
        dtype = torch.promote_types(dtype, aspec.dtype)
        if not dtype.is_floating_point:
            dtype = torch.get_default_dtype()
        self._dtype = dtype
        self._n_x = augmented_width(n, self._history, n_act)
        for key in (self.out_key, self.decision_key, self.decision_next_key):
            observation_spec[key] = Unbounded(
                shape=(*batch_shape, self._n_x + self._n_f), dtype=dtype, device=device
            )
        observation_spec[self.clipped_key] = bool_spec(batch_shape, device)
        return observation_spec

    def __repr__(self) -> str:
        history = self._history if self._resolved else self._history_arg
        forecast = "" if self.forecast is None else f", forecast={self.forecast!r}"
        return f"{type(self).__name__}(history={history}{forecast})"

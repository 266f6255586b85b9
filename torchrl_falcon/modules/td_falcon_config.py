"""TD-FALCON parameter sets ("paper", "pursuit", "lab", "vigilant", the minefield's "best") and their registry."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

Triple = tuple[float, float, float]


@dataclass(frozen=True)
class ReadoutConfig:
    """How a TD-FALCON network reads ``Q(s, a)`` and tests the parts of a state: the extensions
    of the paper's readout, grouped. The defaults are the paper's (eq. 3 on one vigilance for
    the whole state); :class:`TDFalconConfig` holds one as ``readout``, and the trainer's
    overrides reach a field as ``learner.readout.FIELD=VALUE``.

    Args:
        value: the Q a winner node gives, from its value template ``(w0, w1)``: ``"first"``
            (``w0``, the natural reading of eq. 3) or ``"center"`` (``(w0 + 1 - w1) / 2``, the
            middle of the interval the node has absorbed).
        tie_break: how acting picks among allowed actions of equal highest Q: ``"random"``
            (uniformly) or ``"upper"``: the one whose winner node's value interval reaches
            highest (``1 - w1``, the best value the node has absorbed), then uniformly. Under
            eq. (5) with ``β = 1`` a node that once learned a 0 reads 0 for good; ``"upper"``
            prefers, among such ties, a node that also learned better values over one that
            only ever learned 0. Learning is unchanged.
        vigilance: read ``Q(s, a)`` as ``initial_q`` when the node of highest choice for
            ``(s, a)`` fails the state vigilance for ``s`` (a node of other states; the paper's
            readout has no vigilance test). See :class:`~torchrl_falcon.modules.FusionART`.
        part_vigilance: extra vigilances on named parts of the observation, as
            ``((part, ρ_p), ...)`` (e.g. ``(("mine_sonar", 0.9),)``); the env names its parts
            (``part_dims``). A node then learns an input only if it matches each part's dims at
            ``ρ_p`` or better, and an action's Q is read from the best node that does (see
            ``part_vigilance`` in :class:`~torchrl_falcon.modules.FusionART`). ``()`` (the
            paper): one vigilance for the whole state.
        action_vigilance: read ``Q(s, a)`` only from nodes whose action template passes the
            action vigilance for ``a`` (a node of ``a``); False (the paper's readout) lets a
            node of another action answer where it has the highest choice.
        prefer: named parts of the observation as ``((part, ρ_p), ...)``, like
            ``part_vigilance``, that only the readout tests: ``Q(s, a)`` is read from the best
            committed node of ``a`` that passes them where one exists (e.g.
            ``(("target_bearing", 1.0),)``: a node that holds the state's bearing, not one that
            absorbed several), and as without them otherwise.
        part_fallback: with ``part_vigilance``, read ``Q(s, a)`` from the action's node of
            highest choice without the part tests where the part-tested readout would read the
            uncommitted node (a state no node of ``a`` that passes the parts has learned in),
            instead of ``initial_q``.
        fallback_keep: with ``part_fallback``, the parts of ``part_vigilance`` that the
            fallback still tests, as names: ``"name[@]"`` is the part ``name[a]`` for action
            ``a`` (e.g. ``("mine_sonar[@]", "vehicle_sonar[@]")``: in
            :class:`~torchrl_falcon.envs.MinefieldEnv` move ``a`` goes along sonar ray ``a``, so
            a move borrows no value across the ray it takes), and a plain part name is tested
            for every action. ``"name[@?]"`` is ``name[a]`` for the actions that have such a
            part and nothing for the others (a pursuit stay move has no sonar cell of its own).

    Examples:
        >>> ReadoutConfig(part_vigilance=[("mine_sonar[*]", 0.6)], part_fallback=True).part_vigilance
        (('mine_sonar[*]', 0.6),)
        >>> make_config("best").readout.fallback_keep
        ('mine_sonar[@]', 'vehicle_sonar[@]')
    """

    value: Literal["first", "center"] = "first"
    tie_break: Literal["random", "upper"] = "random"
    vigilance: bool = False
    part_vigilance: tuple[tuple[str, float], ...] = ()
    action_vigilance: bool = False
    prefer: tuple[tuple[str, float], ...] = ()
    part_fallback: bool = False
    fallback_keep: tuple[str, ...] = ()

    def __post_init__(self):
        if self.value not in ("first", "center"):
            raise ValueError(f"readout.value={self.value!r} is not valid; expected 'first' or 'center'")
        if self.tie_break not in ("random", "upper"):
            raise ValueError(f"readout.tie_break={self.tie_break!r} is not valid; expected 'random' or 'upper'")
        for name in ("vigilance", "action_vigilance", "part_fallback"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"readout.{name}={getattr(self, name)!r} must be a bool")
        for field in ("part_vigilance", "prefer"):
            parts = getattr(self, field)
            if not isinstance(parts, (tuple, list)) or any(
                    not isinstance(p, (tuple, list)) or len(p) != 2 or not isinstance(p[0], str) or not p[0]
                    or isinstance(p[1], bool) or not isinstance(p[1], (int, float)) or not 0.0 <= p[1] <= 1.0
                    for p in parts) or len({p[0] for p in parts}) != len(parts):
                raise ValueError(f"readout.{field}={parts!r} must be a sequence of (part name, rho in [0, 1]) "
                                 f"pairs with distinct names")
            object.__setattr__(self, field, tuple((str(n), float(r)) for n, r in parts))
        keep = self.fallback_keep
        if not isinstance(keep, (tuple, list)) or any(not isinstance(k, str) or not k for k in keep) \
                or len(set(keep)) != len(keep):
            raise ValueError(f"readout.fallback_keep={keep!r} must be a sequence of distinct part names "
                             f"('name', 'name[i]', 'name[@]' (the part of each action) or 'name[@?]' (of "
                             f"the actions that have one))")
        object.__setattr__(self, "fallback_keep", tuple(keep))
        if keep and not self.part_fallback:
            raise ValueError(f"readout.fallback_keep={tuple(keep)!r} needs readout.part_fallback=True")
        if self.part_fallback and not self.part_vigilance:
            raise ValueError("readout.part_fallback=True needs readout.part_vigilance: it changes what the readout "
                             "does where the part tests leave only the uncommitted node")


@dataclass(frozen=True)
class TDFalconConfig:
    """All parameters of a TD-FALCON learner; the defaults are the paper's minefield set (V-C).

    Channel parameters are ``(state, action, reward)`` triples.

    Args:
        alpha: choice parameters ``α^ck`` of eq. (1).
        beta: learning rates ``β^ck`` of eq. (5) (1 = fast learning).
        gamma: contributions ``γ^ck`` of eq. (1), summing to 1.
        rho: baseline vigilances ``ρ̄^ck`` of eq. (4).
        td_learning_rate: ``α`` of eqs. (6)/(8) (with ``td_learning_schedule="visits"`` its floor).
        td_learning_schedule: ``"fixed"`` (the paper: ``α = td_learning_rate`` always) or
            ``"visits"``: ``α = max(td_learning_rate, 1 / (n + 1))``, where ``n`` is how many
            times the node that answered ``Q(s, a)`` has learned (0 for the uncommitted node).
            With ``value_learning="replace"`` a node's Q is then close to the mean of its first
            ``1 / td_learning_rate`` targets (the bounded rule's ``(1 − Q)`` factor aside),
            where a fixed ``α`` keeps mostly the last few. The count is the answering node's;
            when the resonance search learns into another node, that node's count grows.
        td_discount: ``γ`` of eq. (7).
        initial_q: Q read when the uncommitted node wins ("initial Q values are set to 0"). Must
            be below 1 unless ``reward_as_target``: ``Q = 1`` is a fixed point of the bounded rule.
        epsilon, epsilon_decay, epsilon_min: decayed ε-greedy; ε drops by
            ``epsilon_decay`` at the end of every trial, down to ``epsilon_min``.
        match_tracking, match_tracking_step, overwrite_on_state_match: FusionART switches
            (off in the paper's sets; see :class:`~torchrl_falcon.modules.FusionART`).
        overwrite_match: which channels must match a node perfectly for the overwrite rule:
            ``"state"`` (the rule as the notes word it; a node of the same state and another
            action is overwritten with the new action, so a state keeps one action's node)
            or ``"state_action"`` (only a node of the same state and action is overwritten;
            another action gets a node of its own: one node per exact (state, action)).
        td_rule: ``"q_learning"`` (eq. 7) or ``"sarsa"`` (``Q(s', a')`` of the next action).
        td_update: ``"bounded"`` (eq. 8, the paper: ``ΔQ = α·TD_err·(1 − Q)``) or ``"plain"``
            (``ΔQ = α·TD_err``, then clipped to [0, 1]). Under the bounded rule ``Q = 1`` is a
            fixed point: a value of 1, once read, is never lowered, and every node that learns
            from such a read is given 1 again, whatever the reward. With
            ``td_learning_schedule="visits"`` the plain rule makes a node's Q the exact sample
            mean of its targets.
        bootstrap_truncated: bootstrap ``γ max Q(s')`` at a time-out. False: the paper gives
            a final reward at a time-out (Section V-B), so the trial is over.
        reward_as_target: learn ``Q_new = r`` instead of the TD target. This is what the
            lab code does under the *immediate*-reward scheme (there the TD formula is only
            used for delayed rewards); leave it False for delayed rewards. The logged
            ``td_error`` is then ``r - Q(s, a)``, measured against that target.
        value_learning: how a resonating node learns the reward (Q) channel: ``"fuzzy_and"``
            is eq. (5) as printed, under which a node's Q can only fall (with ``β = 1`` the
            template becomes ``min(w, Q_new)``); ``"replace"`` stores ``Q_new`` (the
            ``w ← (1-β)w + βx`` rule of the lab library's non-fuzzy variant). The state and
            action channels always follow eq. (5).
        readout: the readout extensions, a :class:`ReadoutConfig` (the paper's readout by
            default). In :func:`make_config` and the policy's overrides a dict of its fields
            changes only those fields of the set's readout.
        max_nodes, on_full: optional hard cap on nodes per agent and what happens at it.

    Examples:
        >>> make_config("lab").rho
        (0.2, 0.2, 0.5)
        >>> make_config("paper", td_discount=0.9).td_discount
        0.9
    """

    alpha: Triple = (0.001, 0.001, 0.001)
    beta: Triple = (1.0, 1.0, 1.0)
    gamma: Triple = (0.5, 0.5, 0.0)
    rho: Triple = (0.5, 0.2, 0.5)
    td_learning_rate: float = 0.5
    td_learning_schedule: Literal["fixed", "visits"] = "fixed"
    td_discount: float = 0.95
    initial_q: float = 0.0
    epsilon: float = 0.6
    epsilon_decay: float = 0.002
    epsilon_min: float = 0.0
    match_tracking: bool = False
    match_tracking_step: float = 0.001
    overwrite_on_state_match: bool = False
    overwrite_match: Literal["state", "state_action"] = "state"
    td_rule: Literal["q_learning", "sarsa"] = "q_learning"
    td_update: Literal["bounded", "plain"] = "bounded"
    bootstrap_truncated: bool = False
    reward_as_target: bool = False
    value_learning: Literal["fuzzy_and", "replace"] = "fuzzy_and"
    readout: ReadoutConfig = ReadoutConfig()
    max_nodes: int | None = None
    on_full: Literal["error", "skip"] = "error"

    def __post_init__(self):
        for name in ("td_learning_rate", "td_discount", "initial_q", "epsilon", "epsilon_decay", "epsilon_min",
                     "match_tracking_step"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}={v!r} must be a number in [0, 1]")
        if self.epsilon_min > self.epsilon:
            raise ValueError(f"epsilon_min={self.epsilon_min} must not exceed epsilon={self.epsilon}")
        if self.td_rule not in ("q_learning", "sarsa"):
            raise ValueError(f"td_rule={self.td_rule!r} is not valid; expected 'q_learning' or 'sarsa'")
        if self.td_update not in ("bounded", "plain"):
            raise ValueError(f"td_update={self.td_update!r} is not valid; expected 'bounded' or 'plain'")
        if self.value_learning not in ("fuzzy_and", "replace"):
            raise ValueError(f"value_learning={self.value_learning!r} is not valid; expected 'fuzzy_and' or 'replace'")
        if self.overwrite_match not in ("state", "state_action"):
            raise ValueError(f"overwrite_match={self.overwrite_match!r} is not valid; expected 'state' or "
                             f"'state_action'")
        if self.td_learning_schedule not in ("fixed", "visits"):
            raise ValueError(f"td_learning_schedule={self.td_learning_schedule!r} is not valid; expected 'fixed' or "
                             f"'visits'")
        for name in ("match_tracking", "overwrite_on_state_match", "bootstrap_truncated", "reward_as_target"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}={getattr(self, name)!r} must be a bool")
        if self.initial_q == 1.0 and not self.reward_as_target:
            raise ValueError("initial_q=1.0 is a fixed point of the bounded rule (ΔQ = α·TD_err·(1 − Q) is 0 at "
                             "Q = 1), so a value first read from the uncommitted node could never fall; use "
                             "initial_q in [0, 1), or reward_as_target=True")
        if not isinstance(self.readout, ReadoutConfig):
            raise ValueError(f"readout={self.readout!r} must be a ReadoutConfig")
        for name in ("alpha", "beta", "gamma", "rho"):
            v = getattr(self, name)
            if not isinstance(v, (tuple, list)) or len(v) != 3:
                raise ValueError(f"{name}={v!r} must be a (state, action, reward) triple")


def make_config(config: str | TDFalconConfig = "paper", **overrides) -> TDFalconConfig:
    """A named (or given) configuration with ``overrides`` applied; unknown names are rejected.

    ``readout`` may be a :class:`ReadoutConfig` (it replaces the set's) or a dict of its fields
    (they change only those fields of the set's readout).

    >>> make_config("pursuit").rho
    (0.9, 0.9, 0.9)
    >>> make_config("best", readout=dict(tie_break="upper")).readout.part_fallback  # the rest of the best set's
    True
    """
    if isinstance(config, str):
        if config not in FALCON_CONFIGS:
            raise ValueError(f"config={config!r} is not a known TD-FALCON configuration; "
                             f"expected one of {sorted(FALCON_CONFIGS)}")
        config = FALCON_CONFIGS[config]
    elif not isinstance(config, TDFalconConfig):
        raise ValueError(f"config must be a name or a TDFalconConfig; got {type(config).__name__}")
    fields = {f.name for f in dataclasses.fields(TDFalconConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        readout = {f.name for f in dataclasses.fields(ReadoutConfig)}
        hint = [f"readout.{n.removeprefix('readout_').removesuffix('_readout')}" for n in unknown
                if n.removeprefix("readout_").removesuffix("_readout") in readout]
        raise ValueError(f"unknown TD-FALCON parameter(s) {unknown}; valid ones are {sorted(fields)}"
                         + (f" (readout options are fields of readout: {hint})" if hint else ""))
    readout = overrides.get("readout")
    if isinstance(readout, dict):
        names = {f.name for f in dataclasses.fields(ReadoutConfig)}
        if set(readout) - names:
            raise ValueError(f"unknown readout option(s) {sorted(set(readout) - names)}; valid ones are "
                             f"{sorted(names)}")
        overrides["readout"] = dataclasses.replace(config.readout, **readout)
    return dataclasses.replace(config, **overrides)


#: the options that the paper's equations and Section V-C set (eqs. 1-8, the initial Q and the
#: decayed ε-greedy policy); every other field is an extension, off (or at the paper's reading)
#: in the ``paper`` set; docs/deviations.md describes those the default set turns on.
PAPER_OPTIONS = ("alpha", "beta", "gamma", "rho", "td_learning_rate", "td_discount", "initial_q", "epsilon",
                 "epsilon_decay", "td_rule", "td_update")

FALCON_CONFIGS: dict[str, TDFalconConfig] = {
    # Section V-C, minefield.
    "paper": TDFalconConfig(),
    # Section VI-C, pursuit; γ^ck is not printed there, so the minefield contributions stay.
    "pursuit": TDFalconConfig(rho=(0.9, 0.9, 0.9), epsilon_decay=0.0004, td_discount=0.01),
    # The authors' own code (docs/FALCON_NOTES.md and its public port): choice on state and
    # action only (γ = 1 each there; (0.5, 0.5, 0) ranks nodes identically), initial Q 0.5,
    # ε 0.5 decaying by 0.0005 to 0.005, match tracking and the overwrite rule. Under the
    # immediate-reward scheme that code skips the TD formula and learns Q = r
    # (reward_as_target); for delayed rewards set reward_as_target=False, td_discount=0.9.
    # Its TD learning rate is not recorded in the notes; the paper's 0.5 is kept.
    "lab": TDFalconConfig(alpha=(0.1, 0.1, 0.1), rho=(0.2, 0.2, 0.5), td_discount=0.5, initial_q=0.5,
                          epsilon=0.5, epsilon_decay=0.0005, epsilon_min=0.005, match_tracking=True,
                          overwrite_on_state_match=True, reward_as_target=True),
}
# The lab set with the paper's TD target (eqs. 6-8, γ 0.5 as the lab uses under immediate
# reward) and a reward vigilance of 0.9. With ρ_reward = 0.5 a TD step, which moves Q by at
# most α_Q = 0.5, can never fail the reward test, so no node is ever created by it and the
# network collapses (docs/results/minefield.md); 0.9 lets the reward test split nodes
# whose values differ by more than 0.1. For delayed rewards add td_discount=0.9, as the lab.
FALCON_CONFIGS["vigilant"] = dataclasses.replace(FALCON_CONFIGS["lab"], rho=(0.2, 0.2, 0.9), reward_as_target=False)
FALCON_CONFIGS["minefield"] = FALCON_CONFIGS["paper"]
# The minefield sets that lead to the best (docs/results/minefield.md, docs/deviations.md), each
# the one before plus a switch, all on the lab set with the TD target at γ 0 under immediate
# reward (each step's reward is the value of its move) and 0.9 under delayed reward
# (:data:`DELAYED_REWARD`):
# - "rays_mean": a vigilance of its own for each sonar ray (0.6) and the bearing (1.0); Q read
#   from nodes of the move that pass those parts, falling back to the move's ordinary winner
#   where none does; initial Q 0; each node's Q the sample mean of its targets (visits
#   schedule, α floor 0.05, stored as is);
# - "rays_keep": the fallback still tests the sonar ray the move takes;
# - "rays_range": the target range (``MinefieldEnv(target_range=True)``) as a part of its own (0.9);
# - "best": the plain TD update (``td_update="plain"``), so that a node's Q is the exact
#   sample mean of its targets: under the bounded rule Q = 1 is a fixed point, and one run in
#   ten spread a learned 1 until a single move read 1 everywhere.
# They read the minefield's named parts.
FALCON_CONFIGS["rays_mean"] = dataclasses.replace(
    FALCON_CONFIGS["lab"], initial_q=0.0, reward_as_target=False, td_discount=0.0,
    readout=ReadoutConfig(part_vigilance=(("mine_sonar[*]", 0.6), ("vehicle_sonar[*]", 0.6), ("target_bearing", 1.0)),
                          action_vigilance=True, part_fallback=True),
    td_learning_schedule="visits", value_learning="replace", td_learning_rate=0.05)
FALCON_CONFIGS["rays_keep"] = make_config(
    FALCON_CONFIGS["rays_mean"], readout=dict(fallback_keep=("mine_sonar[@]", "vehicle_sonar[@]")))
FALCON_CONFIGS["rays_range"] = make_config(
    FALCON_CONFIGS["rays_keep"],
    readout=dict(part_vigilance=FALCON_CONFIGS["rays_keep"].readout.part_vigilance + (("target_range", 0.9),)))
FALCON_CONFIGS["best"] = dataclasses.replace(FALCON_CONFIGS["rays_range"], td_update="plain")

# Any other TorchRL env (TDFalconPolicy.for_env through EnvAdapter): the lab set's choice and
# match tracking, with the TD target at γ 0.9 under the plain update, each node's Q the sample
# mean of its targets (visits schedule), Q read from nodes of the action, initial Q 0, and a
# state vigilance of 0.9 and a reward vigilance of 0.9, so that states of different values
# get nodes of their own.
FALCON_CONFIGS["generic"] = dataclasses.replace(
    FALCON_CONFIGS["lab"], rho=(0.9, 0.2, 0.9), initial_q=0.0, reward_as_target=False, td_discount=0.9,
    td_update="plain", td_learning_schedule="visits", value_learning="replace", td_learning_rate=0.05,
    readout=ReadoutConfig(action_vigilance=True))

#: what a set changes under the delayed-reward scheme, where a step's reward is 0 until the
#: trial ends: the TD target with the lab's γ 0.9 (the lab code learns ``Q = r`` only under
#: immediate reward). :class:`~torchrl_falcon.trainers.td_falcon_learner.TDFalconLearner`
#: applies it on an env with ``reward_scheme="delayed"``, to the fields not set explicitly.
DELAYED_REWARD: dict[str, dict] = {
    "lab": dict(reward_as_target=False, td_discount=0.9),
    **dict.fromkeys(("vigilant", "rays_mean", "rays_keep", "rays_range", "best"), dict(td_discount=0.9)),
}

"""A digest of an env's trajectories: the guard a faster env step must pass (bit for bit).

:func:`trajectory_digest` steps an env as a collector does (``step_and_maybe_reset``) under a
policy and hashes every chosen entry of every step, byte for byte, in order: a refactor of
the step that keeps the dynamics exactly keeps the digest; anything else changes it.
``benchmarks/trajectory_digest.py`` runs it on the battle.

    >>> import torchrl_marl_attack as tma
    >>> from torchrl_marl_attack.modules import RandomLegalPolicy
    >>> a = trajectory_digest(tma.make_env("3m", num_envs=4, seed=0, stream="eval"), RandomLegalPolicy(seed=0), steps=20)
    >>> b = trajectory_digest(tma.make_env("3m", num_envs=4, seed=0, stream="eval"), RandomLegalPolicy(seed=0), steps=20)
    >>> a == b and len(a) == 64
    True
"""

from __future__ import annotations

import hashlib

__all__ = ["trajectory_digest", "DIGEST_KEYS"]

#: the entries hashed by default: what the team sees and does, and what the env returns
DIGEST_KEYS = (("agents", "observation"), ("agents", "action_mask"), "state", ("agents", "action"),
               ("next", "reward"), ("next", "done"), ("next", "battle_won"))


def trajectory_digest(env, policy, steps: int, keys=DIGEST_KEYS) -> str:
    """SHA-256 (hex) of ``keys`` over ``steps`` steps of ``env`` under ``policy``, from ``env.reset()``.

    A key the env does not have (``battle_won`` of a task without a win) is skipped.
    Bit-identity holds on one machine and one torch build; compare digests made side by side.
    """
    h = hashlib.sha256()
    td = env.reset()
    for _ in range(int(steps)):
        td = policy(td)
        out, td = env.step_and_maybe_reset(td)
        for key in keys:
            value = out.get(key, None)
            if value is not None:
                h.update(value.contiguous().cpu().numpy().tobytes())
    return h.hexdigest()

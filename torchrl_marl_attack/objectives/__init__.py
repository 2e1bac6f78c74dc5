"""Losses, following TorchRL's LossModule conventions, and the registry of the adversaries' losses.

:data:`ADVERSARY_LOSSES` names the losses ``train_adversary`` may train with (``loss.name`` in its config, or a
Hydra ``loss._target_``); each is built as ``cls(value_network, lambda_=..., tau=..., double_q=...,
regulariser=..., joint=...)`` (the options of :class:`OWRLoss`), then given TorchRL's TD(0) value estimator::

    from torchrl_marl_attack.objectives import OWRLoss, register_adversary_loss

    @register_adversary_loss("owr_hinge")
    class HingeOWRLoss(OWRLoss):
        ...
"""

from torchrl_marl_attack.objectives.owr import OWRLoss
from torchrl_marl_attack.objectives.qmix import RecurrentQMixerLoss
from torchrl_marl_attack.objectives.stability import ActionStabilityLoss
from torchrl_marl_attack.registry import Registry

__all__ = ["ActionStabilityLoss", "OWRLoss", "RecurrentQMixerLoss", "ADVERSARY_LOSSES", "register_adversary_loss",
           "adversary_loss_class", "TEAM_LOSSES", "register_team_loss", "team_loss_class"]

#: name -> the adversary's ``LossModule`` class (``train_adversary``'s ``loss.name``)
ADVERSARY_LOSSES = Registry("adversary loss")


def register_adversary_loss(name: str, *, overwrite: bool = False):
    """Registers a ``LossModule`` class as adversary loss ``name`` (a decorator); it takes OWRLoss's arguments."""

    def add(cls):
        _check_loss(cls, "register_adversary_loss")
        return ADVERSARY_LOSSES.register(name, cls, overwrite=overwrite)

    return add


#: name -> the team's ``LossModule`` class (``train_team``'s ``loss.name``), built as
#: ``cls(agent_network, mixer, double_q=...)`` (the arguments of :class:`RecurrentQMixerLoss`)
TEAM_LOSSES = Registry("team loss")


def register_team_loss(name: str, *, overwrite: bool = False):
    """Registers a ``LossModule`` class as team loss ``name`` (a decorator); it takes RecurrentQMixerLoss's arguments."""

    def add(cls):
        _check_loss(cls, "register_team_loss")
        return TEAM_LOSSES.register(name, cls, overwrite=overwrite)

    return add


def _check_loss(cls, what: str) -> None:
    from torchrl.objectives import LossModule

    if not (isinstance(cls, type) and issubclass(cls, LossModule)):
        raise TypeError(f"{what} takes a torchrl LossModule subclass, got {cls!r}")


def team_loss_class(name: str | None = None, target: str | None = None):
    """The team's loss class of ``loss.name`` (default ``"recurrent_qmix"``) or ``loss._target_`` (a class path)."""
    return _loss_class(TEAM_LOSSES, name or "recurrent_qmix", target)


def adversary_loss_class(name: str | None = None, target: str | None = None):
    """The loss class of ``loss.name`` (a registered name, default ``"owr"``) or ``loss._target_`` (a class path,
    ``"package.module.Class"``, as Hydra names it); a clear error for an unknown one."""
    return _loss_class(ADVERSARY_LOSSES, name or "owr", target)


def _loss_class(registry: Registry, name: str, target: str | None):
    if target is not None:
        from hydra.utils import get_class
        from torchrl.objectives import LossModule

        try:
            cls = get_class(str(target))
        except Exception as err:
            raise ValueError(f"loss._target_={target!r} cannot be imported ({err})") from None
        if not (isinstance(cls, type) and issubclass(cls, LossModule)):
            raise ValueError(f"loss._target_={target!r} is not a torchrl LossModule class")
        return cls
    return registry.get(name)


register_adversary_loss("owr")(OWRLoss)
register_team_loss("recurrent_qmix")(RecurrentQMixerLoss)

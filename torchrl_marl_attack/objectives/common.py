"""What the project's losses share: a one-step TD target with a configurable discount."""

from __future__ import annotations

from torchrl.objectives import LossModule, ValueEstimators

__all__ = ["TD0LossModule"]


class TD0LossModule(LossModule):
    """A ``LossModule`` whose target is a one-step TD(0) target computed in ``forward``.

    The recurrent QMIX target and the masked DQN target need the networks unrolled
    over episodes or masked maxima, which TorchRL's value estimators do not do; the
    discount is still set the TorchRL way, ``make_value_estimator(ValueEstimators.TD0,
    gamma=...)``, and any other estimator is refused.
    """

    default_value_estimator = ValueEstimators.TD0
    gamma: float = 0.99

    def make_value_estimator(self, value_type: ValueEstimators = None, **hyperparams):
        """Sets the discount; only one-step TD(0) targets are computed."""
        value_type = self.default_value_estimator if value_type is None else value_type
        if value_type != ValueEstimators.TD0:
            raise NotImplementedError(f"{type(self).__name__} computes one-step TD(0) targets; got {value_type}")
        gamma = hyperparams.pop("gamma", self.gamma)
        if hyperparams:
            raise TypeError(f"unexpected value-estimator arguments {sorted(hyperparams)}; only gamma is accepted")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {gamma}")
        self.gamma = float(gamma)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass  # no estimator object to forward keys to

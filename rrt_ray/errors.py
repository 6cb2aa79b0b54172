"""The project's error types: the bottom of the import order, so any module can raise them."""

import functools


class ConfigError(ValueError):
    """A bad config value: the message is one line naming the field, the value and what is allowed."""


class DivergenceError(ArithmeticError):
    """A learner diverged (a non-finite TD loss, Q value or weight, or |Q| above learner.divergence_limit).

    `arm` is filled in by the arm runner; the message is one line naming the arm, the update and the quantity."""

    def __init__(self, *, update: int, quantity: str, value: float, limit: float | None = None, arm: str = ""):
        self.update, self.quantity, self.value, self.limit, self.arm = update, quantity, value, limit, arm
        super().__init__(str(self))

    def __str__(self) -> str:
        why = "non-finite" if self.limit is None else f"|value| above learner.divergence_limit={self.limit:g}"
        who = f"{self.arm}: " if self.arm else ""
        return f"{who}diverged at update {self.update}: {self.quantity}={self.value:g} ({why})"

    def __reduce__(self):  # keyword-only fields: pickled by name (a Ray task hands it back to the driver)
        return functools.partial(DivergenceError, update=self.update, quantity=self.quantity, value=self.value,
                                 limit=self.limit, arm=self.arm), ()

    def as_dict(self) -> dict:
        return {"arm": self.arm, "update": self.update, "quantity": self.quantity,
                "value": self.value if abs(self.value) < float("inf") else str(self.value), "limit": self.limit}

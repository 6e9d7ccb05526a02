"""A weighted sum of registered losses: Dice + focal, Dice + BCE, or any mix.

    L(pred, target) = sum_i w_i L_i(pred, target)

Each term is a loss config of its own (`name` and its keys) with a `weight` (default 1). The
terms share the combination's `from_logits`; each term reduces to one value (mean or sum), as
its parts reduce differently (Dice per image, BCE and focal per pixel).
"""

from __future__ import annotations

import inspect
from typing import Annotated, Any, get_args

from torch import Tensor, nn

from dflow.config.schema import NonEmpty, Range, check_value
from dflow.losses._reduce import OneValue
from dflow.registry import LOSSES

# a term's own keys besides its loss's (dflow.training.validate checks them before any work)
TERM_KEYS: dict[str, Any] = {"name": Annotated[str, NonEmpty()], "weight": Annotated[float, Range(0)]}
# the keys the terms take from the combination, not from their own config
SHARED = ("from_logits", "reduction")


@LOSSES.register("combined")
class CombinedLoss(nn.Module):
    """forward(pred: logits or probabilities, target in {0, 1}, same shape) -> the weighted sum"""

    def __init__(
        self,
        terms: Annotated[list[dict[str, Any]], NonEmpty()],
        from_logits: bool = True,
        reduction: OneValue = "mean",
    ):
        super().__init__()
        if not terms:
            raise ValueError("a combined loss needs at least one term: loss.terms is empty")
        if reduction not in get_args(OneValue):
            raise ValueError(
                f"a combined loss reduces each term to one value ({' or '.join(get_args(OneValue))}); got {reduction!r}"
            )
        self.losses = nn.ModuleList()
        self.weights: list[float] = []
        for i, term in enumerate(terms):
            term = dict(term)
            if "name" not in term:
                raise ValueError(f"loss.terms[{i}] names no loss: give it name: dice, focal, bce, ...")
            name = term.pop("name")
            if name == "combined":
                raise ValueError(f"loss.terms[{i}] is itself combined: list its terms here instead")
            weight = float(term.pop("weight", 1.0))
            check_value(f"loss.terms.{i}.weight", weight, TERM_KEYS["weight"])
            cls = LOSSES.get(name)  # an unknown name: the registry's message, with the known ones
            known = set(inspect.signature(cls).parameters) - {*SHARED, "self"}
            unknown = sorted(set(term) - known)
            if unknown:
                raise ValueError(
                    f"loss.terms[{i}] ({name}) takes no key {', '.join(unknown)}; its keys: "
                    f"weight, {', '.join(sorted(known)) or '(none)'}"
                )
            self.losses.append(cls(from_logits=from_logits, reduction=reduction, **term))
            self.weights.append(weight)

    def forward(self, pred: Tensor, target: Tensor) -> Tensor:
        return sum(weight * loss(pred, target) for weight, loss in zip(self.weights, self.losses, strict=True))

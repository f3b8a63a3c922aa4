"""scikit-learn's estimator protocol, without depending on scikit-learn.

Parameters are exactly the constructor's keyword arguments, stored under the same names and
never changed by ``fit``; fitted state ends in an underscore. That is what lets ``clone``
copy a configuration, a sweep vary one parameter, and a worker rebuild an estimator.
"""

from __future__ import annotations

import inspect
from typing import Any

__all__ = ["ParamsMixin", "clone"]


class ParamsMixin:
    """``get_params`` / ``set_params`` / ``repr`` from the constructor's signature."""

    @classmethod
    def _param_names(cls) -> list[str]:
        signature = inspect.signature(cls.__init__)
        return sorted(
            name
            for name, p in signature.parameters.items()
            if name != "self" and p.kind is p.POSITIONAL_OR_KEYWORD
        )

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        """The constructor arguments of this estimator (``deep`` accepted for compatibility)."""
        return {name: getattr(self, name) for name in self._param_names()}

    def set_params(self, **params: Any) -> ParamsMixin:
        """Change parameters; unknown names raise ``ValueError``. Returns self."""
        valid = set(self._param_names())
        for name, value in params.items():
            if name not in valid:
                raise ValueError(
                    f"{type(self).__name__} has no parameter {name!r} "
                    f"(valid: {', '.join(sorted(valid))})"
                )
            setattr(self, name, value)
        return self

    def __repr__(self) -> str:
        defaults = {
            name: p.default for name, p in inspect.signature(type(self).__init__).parameters.items()
        }
        changed = [
            f"{name}={value!r}"
            for name, value in self.get_params().items()
            if defaults.get(name, inspect.Parameter.empty) != value
        ]
        return f"{type(self).__name__}({', '.join(changed)})"


def clone(estimator: ParamsMixin) -> ParamsMixin:
    """A new, unfitted estimator with the same parameters."""
    return type(estimator)(**estimator.get_params())

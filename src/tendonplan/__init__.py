"""tendonplan: motion and inspection planning for tendon-driven, self-insulating arms."""

from tendonplan.errors import TendonplanError, UserInputError

__version__ = "0.1.0"

__all__ = ["TendonplanError", "UserInputError", "__version__"]

"""Re-export of the user-input error so pipeline code raises the same type the CLI catches."""
from depth.errors import InputError

__all__ = ["InputError"]

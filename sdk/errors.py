"""Public error types (re-exported from the runtime so that both layers raise the same classes)."""

from catfree3d.runtime.errors import BundleError, InputError

__all__ = ["BundleError", "InputError"]

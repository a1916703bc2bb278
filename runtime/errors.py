"""Error types shared by the runtime and the SDK; the CLI maps them to exit codes."""


class InputError(ValueError):
    """Bad user input (image, boxes, depth, intrinsics, files): CLI exit code 2, one-line message."""


class BundleError(RuntimeError):
    """A missing, tampered or inconsistent model bundle: CLI exit code 2, one-line message naming the file."""

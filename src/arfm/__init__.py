"""arfm: Adaptive Reinforced Flow Matching for vision-language-action flow policies.

``arfm.core`` is the self-contained mathematics (importable by any training loop); the rest of
the package is the pipeline around it (see docs/design.md).
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("arfm")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0+unknown"

# Minimal stub: this compiled extension ships no type information, so every attribute is
# typed Any for pyright instead of being reported as unknown.
from typing import Any

def __getattr__(name: str) -> Any: ...

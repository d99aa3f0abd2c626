"""A plugin module that fails at import (the registry must name it and carry on)."""

raise ImportError("demo plugin deliberately broken: missing dependency 'warp_core'")

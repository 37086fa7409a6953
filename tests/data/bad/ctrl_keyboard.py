"""A hostile controller file: raises KeyboardInterrupt at import (bad-input corpus)."""

raise KeyboardInterrupt

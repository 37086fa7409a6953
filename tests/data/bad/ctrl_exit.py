"""A hostile controller file: exits the interpreter at import (bad-input corpus)."""

raise SystemExit(0)

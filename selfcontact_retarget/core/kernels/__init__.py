"""The compiled path: numba loops over flat float64 arrays, one module per stage they accelerate.
They know no model class, only arrays and integer tables, so every layer above may call them.
May import: core.conventions and core.compiled only (and one another)."""

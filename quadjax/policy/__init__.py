"""Policies as files and networks: the NumPy runtime of exported policies (`runtime`, public
as `quadjax.inference`; it needs no JAX), their writer (`export`) and the Flax actor and
critic (`networks`). Importing this package imports no JAX."""

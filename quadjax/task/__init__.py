"""The training task built on `quadjax.sim`: the Brax environment with its observation and
reward (`env`), batching and fresh auto-resets (`wrappers`), the rotor symmetry maps
(`symmetry`) and the Gymnasium interface (`gymnasium_env`)."""

"""The vehicle model of docs/SPEC.md: parameters and presets (`params`), the pure rigid-body
and motor dynamics (`dynamics`), goal trajectories and wind (`trajectories`), and the
vehicle randomisation and start distributions (`randomization`). Depends on nothing else in quadjax."""

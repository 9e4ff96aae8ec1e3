"""Closed-loop flights: the recorded batch flight (`engine`) and the SPEC section 5
evaluation, its cases, controllers and metrics (`evaluation`)."""

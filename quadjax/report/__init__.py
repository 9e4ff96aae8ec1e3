"""Reports: the evaluation suite (`suite`), its tables and figures (`tables`), the scenario
report (`scenarios`), the MuJoCo model of the vehicle (`mjcf`) and offscreen videos (`render`)."""

"""Package data: the embedded rig files (``uts-half-car.toml``) and their CAN databases (``*.dbc``)."""

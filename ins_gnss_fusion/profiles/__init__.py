"""Parameter profiles of known vehicles: the values a user would give for them."""

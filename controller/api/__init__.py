"""The controller's zenoh face: key expressions (`keys`), payload schemas (`messages`), session configuration
(`session`). Service, clients and tests all use these three modules, so the wire format has one definition."""

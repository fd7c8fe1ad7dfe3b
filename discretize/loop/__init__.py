"""The closed loop in Python: the plant-controller interface, the controllers (open loop,
backstepping, adaptive backstepping with the passive identifier and update laws, a held
policy), the one driver, its results and its failures."""

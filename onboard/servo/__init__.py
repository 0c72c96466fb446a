"""Servo board link: the serial protocol codec (``protocol``) and the pyserial link (``link``)."""

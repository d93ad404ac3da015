"""MAVLink link layer: the pure codec (``codec``) and asyncio transports (``transport``)."""

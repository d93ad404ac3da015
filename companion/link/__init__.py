"""MAVLink link layer: the pure codec (``codec``, its message families in ``messages``) and asyncio transports (``transport``)."""

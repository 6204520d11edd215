"""MAVLink for the project: a sans-I/O codec, asyncio transports, PX4 specifics."""

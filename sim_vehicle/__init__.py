"""Software vehicle: the Qball-X4 horizontal response as a steppable plant."""

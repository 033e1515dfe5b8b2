"""Dynamics and effects: the time stepper, the force effects (contact, walls, registered body forces), the IMEX Newton step, random starts and reseeding."""

"""Lubrication: the near-field resistance corrections (two-sphere functions, the FCM-consistent tables in data/)."""

"""suspflow."""

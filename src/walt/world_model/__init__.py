"""The embedded frozen BEV world model and the interface an external world model fills."""

"""Renderers: data -> C sources (Jinja2 templates), figures and generated doc sections.
Planning and the twins never import this package."""

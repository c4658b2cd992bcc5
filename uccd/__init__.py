"""uccd — uncertain control co-design of the simple strain-actuated solar array on msmpc."""

__all__: list[str] = []

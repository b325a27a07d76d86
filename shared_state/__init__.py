"""The fleet's replicated view, the plan order and the msgpack wire codec (pure)."""

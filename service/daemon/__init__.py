"""The graspd daemon (`graspd run`): the main asyncio process and its worker processes."""

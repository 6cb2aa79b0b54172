"""Collection pools (inline or on Ray explorer actors) and the run checkpoints they resume from.

Only `ray_pool` imports Ray at module level; `pool.make_pool` imports it only when
explorer.num_actors > 0.
"""

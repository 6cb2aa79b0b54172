"""Collection pools (inline, or on Ray explorer actors), plain functions on Ray tasks (`tasks`), and the one
place Ray is started (`ray_start`).

Only `ray_pool` imports Ray at module level; `pool.make_pool` imports it only when
explorer.num_actors > 0, `tasks.RayTasks` and `ray_start.start_ray` only when called.
"""

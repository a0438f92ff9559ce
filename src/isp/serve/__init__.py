"""Real-robot deployment: policy server, client, camera pipeline and action-chunk executor.

On the GPU machine::

    isp serve --checkpoint runs/square/checkpoints/best --host 0.0.0.0 --token $SECRET --device cuda

On the robot (the server keeps the observation history; send only the latest frame)::

    from isp.client import ChunkExecutor, PolicyClient

    client = PolicyClient("ws://gpu-box:8765", token=SECRET)
    client.reset()
    executor = ChunkExecutor.from_client(client, get_frame=robot.frame, on_action=robot.command, rate_hz=5)
    executor.run(duration=60.0)

Modules: ``protocol`` (msgpack wire format), ``server`` (asyncio WebSocket server), ``session``
(per-robot agent state and frame checks), ``client`` (synchronous client), ``executor`` (fixed-rate
chunk execution hiding latency), ``remote_agent`` / ``closed_loop`` (the simulator as the robot),
``cli_serve`` (``isp serve``). The camera pipeline is :mod:`isp.data.camera`.
"""

"""The SlotVLA evaluator: real LIBERO episodes, many at once, across worker processes or Ray actors.

Never imports torch: it runs on simulator-only machines and inside Ray workers. The policy is either
served (through `slotvla_client`), the scripted expert (`slotvla.libero.expert`) or a zero action.
"""

# the embedded world at scale=tiny (only what differs from world/embedded.yaml)
logs: {train: 12, val: 6, test: 6}

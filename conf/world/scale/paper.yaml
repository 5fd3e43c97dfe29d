# the embedded world at scale=paper (only what differs from world/embedded.yaml)
logs: {train: 12000, val: 1000, test: 2000}

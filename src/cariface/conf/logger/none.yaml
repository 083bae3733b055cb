# no logger (metrics still reach metrics.json)

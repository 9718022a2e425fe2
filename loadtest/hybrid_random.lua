-- wrk script: POST hybrid queries of BATCH fresh uniform 7-DOF configurations (in [-pi, pi])
-- to $TARGET_PATH, so that every request asks the sensor about configurations the model has not
-- seen; prints one machine-readable RESULT line at the end (as query.lua).
local batch = tonumber(os.getenv("BATCH") or "16")
local threshold = os.getenv("THRESHOLD") or "0.2"
local counter = 0

wrk.method = "POST"
wrk.path = os.getenv("TARGET_PATH")
wrk.headers["Content-Type"] = "application/json"

setup = function(thread)
  counter = counter + 1
  thread:set("seed", counter)
end

init = function(args)
  math.randomseed(seed or 1)
end

request = function()
  local parts = {}
  for i = 1, batch do
    local q = {}
    for j = 1, 7 do
      q[j] = string.format("%.6f", (2 * math.random() - 1) * math.pi)
    end
    parts[i] = "[" .. table.concat(q, ", ") .. "]"
  end
  local body = '{"mode": "hybrid", "threshold": ' .. threshold .. ', "configurations": ['
    .. table.concat(parts, ", ") .. "]}"
  return wrk.format(nil, nil, nil, body)
end

done = function(summary, latency, requests)
  local e = summary.errors
  local errors = e.connect + e.read + e.write + e.timeout + e.status
  io.write(string.format("RESULT requests=%d seconds=%.3f p50_ms=%.3f p90_ms=%.3f p99_ms=%.3f errors=%d\n",
    summary.requests, summary.duration / 1e6,
    latency:percentile(50) / 1000, latency:percentile(90) / 1000, latency:percentile(99) / 1000,
    errors))
end

-- wrk script: POST the JSON body in the file named by $BODY to the path in $TARGET_PATH, and
-- print one machine-readable RESULT line at the end.
local body_file = os.getenv("BODY")
local f = assert(io.open(body_file, "rb"), "cannot open " .. tostring(body_file))
local body = f:read("*a")
f:close()

wrk.method = "POST"
wrk.path = os.getenv("TARGET_PATH")
wrk.body = body
wrk.headers["Content-Type"] = "application/json"
local token = os.getenv("CLEARANCE_API_TOKEN")
if token ~= nil and token ~= "" then
  wrk.headers["Authorization"] = "Bearer " .. token
end

local non2xx = 0
response = function(status, headers, body)
  if status < 200 or status > 299 then
    non2xx = non2xx + 1
  end
end

done = function(summary, latency, requests)
  local e = summary.errors
  local errors = e.connect + e.read + e.write + e.timeout + e.status
  io.write(string.format("RESULT requests=%d seconds=%.3f p50_ms=%.3f p90_ms=%.3f p99_ms=%.3f errors=%d\n",
    summary.requests, summary.duration / 1e6,
    latency:percentile(50) / 1000, latency:percentile(90) / 1000, latency:percentile(99) / 1000,
    errors))
end

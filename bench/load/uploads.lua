-- wrk script of bench/load/uploads.py: POST /v1/trips with a distinct trip each time.
--
-- Each body is two concatenated gzip members (one gzip stream, RFC 1952): a small member
-- '{"trip_id":"load-...",' written per trip by uploads.py, and one big member holding the rest
-- of a simulated 10-minute trip. So every upload is a new trip (its own id and sha256) while
-- the load generator only concatenates bytes. Tokens rotate over many devices.
-- Environment: LOAD_DIR (prefixes.bin, rest.bin, tokens.txt), LOAD_MAX_REQUESTS.

local here = debug.getinfo(1, "S").source:match("^@(.*/)") or "./"
local report = dofile(here .. "report.lua")
local threads = {}

function setup(thread)
  table.insert(threads, thread)
end

local prefixes = {}
local rest = nil
local tokens = {}
local sent = 0
local limit = 0
counts = {}

local function slurp(path)
  local f = assert(io.open(path, "rb"))
  local data = f:read("*a")
  f:close()
  return data
end

function init(args)
  local dir = os.getenv("LOAD_DIR")
  limit = tonumber(os.getenv("LOAD_MAX_REQUESTS") or "100000")
  rest = slurp(dir .. "/rest.bin")
  local data = slurp(dir .. "/prefixes.bin")
  local pos = 1
  while pos <= #data do
    local b1, b2, b3, b4 = data:byte(pos, pos + 3)
    local len = ((b1 * 256 + b2) * 256 + b3) * 256 + b4
    prefixes[#prefixes + 1] = data:sub(pos + 4, pos + 3 + len)
    pos = pos + 4 + len
  end
  for line in io.lines(dir .. "/tokens.txt") do
    tokens[#tokens + 1] = line
  end
end

function request()
  sent = sent + 1
  if sent >= limit or sent >= #prefixes then
    wrk.thread:stop()
  end
  local i = ((sent - 1) % #prefixes) + 1
  local headers = {
    ["Content-Type"] = "application/json",
    ["Content-Encoding"] = "gzip",
    ["Authorization"] = "Bearer " .. tokens[((sent - 1) % #tokens) + 1],
  }
  return wrk.format("POST", "/v1/trips", headers, prefixes[i] .. rest)
end

function response(status, headers, body)
  local key = tostring(status)
  counts[key] = (counts[key] or 0) + 1
end

function done(summary, latency, requests)
  report.print_counts(threads)
end

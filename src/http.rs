//! A small HTTP/1.1 server for `defo-train serve`: one thread per connection (at most
//! [`Limits::connections`] at once), keep-alive, and a bound on every size it reads from a client.
//!
//! Why not an HTTP crate: the one used before (tiny_http 0.12) allocates a buffer of the
//! request's `Content-Length` when it discards an unread body, so one request claiming 10^18
//! bytes aborted the process. Here the request line, the header block, the number of headers
//! and the body each have a limit ([`Limits`]) checked before anything of that size is
//! allocated; a request over one is answered 400, 413 or 431 and its connection closed. Clients
//! that stall are dropped after [`Limits::idle`]. Requests whose `Host` is not a loopback name or
//! an IP literal are refused with 421 (DNS rebinding: a page of another site whose name resolves
//! to 127.0.0.1 must not reach the server); HTTP/1.0 requests may omit `Host`.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// Sizes and times a client may use.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Longest request line (method, target with its query, version), bytes.
    pub line: usize,
    /// Largest header block, bytes.
    pub header_bytes: usize,
    /// Most headers in one request.
    pub headers: usize,
    /// Connections served at once; more wait in the listen backlog.
    pub connections: usize,
    /// How long a connection may be silent (between requests or inside one).
    pub idle: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            line: 8 << 10,
            header_bytes: 32 << 10,
            headers: 100,
            connections: 64,
            idle: Duration::from_secs(30),
        }
    }
}

/// One parsed request.
#[derive(Debug, Clone)]
pub struct Request {
    pub method: String,
    /// The target's path (before `?`), not decoded.
    pub path: String,
    /// The query string (after `?`), not decoded; empty when there is none.
    pub query: String,
    /// Header names lower-cased.
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Request {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
}

/// One response.
#[derive(Debug, Clone)]
pub struct Response {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Response {
    pub fn new(status: u16, content_type: &str, body: Vec<u8>) -> Response {
        Response {
            status,
            headers: vec![("Content-Type".into(), content_type.into())],
            body,
        }
    }

    /// A plain-text answer (the message and a newline).
    pub fn text(status: u16, msg: &str) -> Response {
        Response::new(
            status,
            "text/plain; charset=utf-8",
            format!("{msg}\n").into_bytes(),
        )
    }

    pub fn with_header(mut self, k: &str, v: &str) -> Response {
        self.headers.push((k.into(), v.into()));
        self
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        204 => "No Content",
        400 => "Bad Request",
        404 => "Not Found",
        405 => "Method Not Allowed",
        408 => "Request Timeout",
        409 => "Conflict",
        411 => "Length Required",
        413 => "Content Too Large",
        414 => "URI Too Long",
        421 => "Misdirected Request",
        431 => "Request Header Fields Too Large",
        500 => "Internal Server Error",
        501 => "Not Implemented",
        503 => "Service Unavailable",
        505 => "HTTP Version Not Supported",
        _ => "",
    }
}

/// Whether `host` (a `Host` header: name or address, optional port) names this machine's
/// loopback or is an IP literal: what a DNS-rebinding page cannot send.
pub fn allowed_host(host: &str) -> bool {
    let h = host.trim();
    // "[::1]:8470", "[::1]", "127.0.0.1:8470", "localhost:8470", "localhost"
    let name = if let Some(rest) = h.strip_prefix('[') {
        match rest.split_once(']') {
            Some((addr, port)) if port.is_empty() || valid_port(port) => {
                return addr.parse::<std::net::Ipv6Addr>().is_ok();
            }
            _ => return false,
        }
    } else {
        match h.rsplit_once(':') {
            Some((n, port)) if valid_port(port) => n,
            Some(_) => return false,
            None => h,
        }
    };
    let name = name.strip_suffix('.').unwrap_or(name).to_ascii_lowercase();
    name.parse::<std::net::Ipv4Addr>().is_ok()
        || name == "localhost"
        || name.ends_with(".localhost")
}

fn valid_port(p: &str) -> bool {
    let p = p.strip_prefix(':').unwrap_or(p);
    !p.is_empty() && p.len() <= 5 && p.bytes().all(|b| b.is_ascii_digit())
}

/// Why a request could not be read: the answer to give (then the connection closes), or none
/// (the client went away or stalled).
enum ReadError {
    Answer(u16, String),
    Gone,
}

/// Reads one line ending in LF (CR LF or LF) of at most `max` bytes, without the line end.
/// `Ok(None)`: the connection ended before any byte.
fn read_line<R: BufRead>(r: &mut R, max: usize, what: &str) -> Result<Option<String>, ReadError> {
    let mut line = Vec::new();
    loop {
        let buf = match r.fill_buf() {
            Ok(b) => b,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => continue,
            Err(_) => return Err(ReadError::Gone),
        };
        if buf.is_empty() {
            return if line.is_empty() {
                Ok(None)
            } else {
                Err(ReadError::Gone)
            };
        }
        let (take, done) = match buf.iter().position(|&b| b == b'\n') {
            Some(i) => (i + 1, true),
            None => (buf.len(), false),
        };
        if line.len() + take > max + 2 {
            let status = if what == "request line" { 414 } else { 431 };
            return Err(ReadError::Answer(
                status,
                format!("the {what} is longer than {max} bytes"),
            ));
        }
        line.extend_from_slice(&buf[..take]);
        r.consume(take);
        if done {
            line.pop();
            if line.last() == Some(&b'\r') {
                line.pop();
            }
            return String::from_utf8(line)
                .map(Some)
                .map_err(|_| ReadError::Answer(400, format!("the {what} is not UTF-8 text")));
        }
    }
}

/// Reads one request; `Ok(None)` when the client closed the connection between requests.
/// `max_body(method, path)` is the largest body that request may have.
fn read_request<R: BufRead>(
    r: &mut R,
    lim: &Limits,
    max_body: &dyn Fn(&str, &str) -> usize,
) -> Result<Option<(Request, bool)>, ReadError> {
    // blank lines before a request are allowed (RFC 9112 2.2)
    let line = loop {
        match read_line(r, lim.line, "request line")? {
            None => return Ok(None),
            Some(l) if l.is_empty() => continue,
            Some(l) => break l,
        }
    };
    let bad = |m: &str| ReadError::Answer(400, m.to_string());
    let mut parts = line.split(' ');
    let (method, target, version) = match (parts.next(), parts.next(), parts.next(), parts.next()) {
        (Some(m), Some(t), Some(v), None) if !m.is_empty() && !t.is_empty() => (m, t, v),
        _ => return Err(bad("the request line is not 'METHOD TARGET HTTP/1.x'")),
    };
    let http11 = match version {
        "HTTP/1.1" => true,
        "HTTP/1.0" => false,
        v if v.starts_with("HTTP/") => {
            return Err(ReadError::Answer(
                505,
                format!("{v} is not served (HTTP/1.0 or 1.1)"),
            ))
        }
        _ => return Err(bad("the request line is not 'METHOD TARGET HTTP/1.x'")),
    };
    if !method.bytes().all(|b| b.is_ascii_uppercase()) {
        return Err(bad("the method is not a token of capital letters"));
    }
    let mut headers: Vec<(String, String)> = Vec::new();
    let mut header_bytes = 0usize;
    loop {
        let left = lim.header_bytes.saturating_sub(header_bytes);
        let h = match read_line(r, left, "header block")? {
            Some(h) => h,
            None => return Err(ReadError::Gone),
        };
        if h.is_empty() {
            break;
        }
        header_bytes += h.len() + 2;
        if headers.len() == lim.headers {
            return Err(ReadError::Answer(
                431,
                format!("more than {} headers", lim.headers),
            ));
        }
        let (k, v) = h
            .split_once(':')
            .filter(|(k, _)| !k.is_empty() && !k.contains([' ', '\t']))
            .ok_or_else(|| bad("a header line is not 'Name: value'"))?;
        headers.push((k.to_ascii_lowercase(), v.trim().to_string()));
    }
    fn all<'a>(headers: &'a [(String, String)], name: &'a str) -> impl Iterator<Item = &'a str> {
        headers
            .iter()
            .filter(move |(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
    let get = |name: &'static str| all(&headers, name);
    let hosts: Vec<&str> = get("host").collect();
    match hosts.as_slice() {
        [] if !http11 => {}
        [h] if allowed_host(h) => {}
        [_] => {
            return Err(ReadError::Answer(
                421,
                "the Host is not a loopback name or an IP address (this server answers only \
                 requests for localhost, 127.0.0.1, [::1] or its IP)"
                    .into(),
            ))
        }
        [] => return Err(bad("an HTTP/1.1 request needs a Host header")),
        _ => return Err(bad("more than one Host header")),
    }
    if get("transfer-encoding").next().is_some() {
        return Err(ReadError::Answer(
            411,
            "chunked or encoded request bodies are not accepted: send Content-Length".into(),
        ));
    }
    let lengths: Vec<&str> = get("content-length").collect();
    let length = match lengths.as_slice() {
        [] => 0,
        [l] if !l.is_empty() && l.len() <= 20 && l.bytes().all(|b| b.is_ascii_digit()) => {
            l.parse::<u64>().unwrap_or(u64::MAX)
        }
        [_] => return Err(bad("Content-Length is not a number of bytes")),
        _ => return Err(bad("more than one Content-Length")),
    };
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let most = max_body(method, path) as u64;
    if length > most {
        return Err(ReadError::Answer(
            413,
            format!("a body of {length} bytes; {method} {path} takes at most {most}"),
        ));
    }
    let mut body = vec![0u8; length as usize];
    r.read_exact(&mut body).map_err(|_| ReadError::Gone)?;
    // the Connection header's tokens (comma-separated, any case)
    let connection = |token: &str| {
        headers
            .iter()
            .filter(|(k, _)| k == "connection")
            .any(|(_, v)| v.split(',').any(|t| t.trim().eq_ignore_ascii_case(token)))
    };
    let (close, keep_alive) = (connection("close"), connection("keep-alive"));
    let keep = !close && (http11 || keep_alive);
    Ok(Some((
        Request {
            method: method.to_string(),
            path: path.to_string(),
            query: query.to_string(),
            headers,
            body,
        },
        keep,
    )))
}

/// Parses one request from `bytes` as the server would read it from a connection: `Ok` with
/// the request, or `Err((status, message))` with the answer the server would give (status 0:
/// the bytes end before a request does). For tests and the fuzzer.
pub fn parse_request(
    bytes: &[u8],
    lim: &Limits,
    max_body: &dyn Fn(&str, &str) -> usize,
) -> Result<Request, (u16, String)> {
    let mut r = std::io::BufReader::new(bytes);
    match read_request(&mut r, lim, max_body) {
        Ok(Some((rq, _))) => Ok(rq),
        Ok(None) | Err(ReadError::Gone) => Err((0, "the request is incomplete".into())),
        Err(ReadError::Answer(s, m)) => Err((s, m)),
    }
}

fn write_response(
    s: &mut TcpStream,
    resp: &Response,
    keep: bool,
    head_only: bool,
) -> std::io::Result<()> {
    let mut head = format!("HTTP/1.1 {} {}\r\n", resp.status, reason(resp.status));
    for (k, v) in &resp.headers {
        // header values come from the program, never from a request; no line breaks in them
        head.push_str(&format!("{k}: {}\r\n", v.replace(['\r', '\n'], " ")));
    }
    head.push_str(&format!("Content-Length: {}\r\n", resp.body.len()));
    head.push_str(if keep {
        "Connection: keep-alive\r\n\r\n"
    } else {
        "Connection: close\r\n\r\n"
    });
    let mut out = Vec::with_capacity(head.len() + resp.body.len());
    out.extend_from_slice(head.as_bytes());
    if !head_only {
        out.extend_from_slice(&resp.body);
    }
    s.write_all(&out)?;
    s.flush()
}

fn connection(
    stream: TcpStream,
    lim: &Limits,
    max_body: &dyn Fn(&str, &str) -> usize,
    handler: &dyn Fn(&Request) -> Response,
) {
    let _ = stream.set_read_timeout(Some(lim.idle));
    let _ = stream.set_write_timeout(Some(lim.idle));
    let _ = stream.set_nodelay(true);
    let Ok(mut w) = stream.try_clone() else {
        return;
    };
    let mut r = BufReader::with_capacity(8 << 10, stream);
    loop {
        match read_request(&mut r, lim, max_body) {
            Ok(None) | Err(ReadError::Gone) => return,
            Err(ReadError::Answer(status, msg)) => {
                let _ = write_response(&mut w, &Response::text(status, &msg), false, false);
                let _ = w.shutdown(std::net::Shutdown::Write);
                linger(r.get_mut());
                return;
            }
            Ok(Some((rq, keep))) => {
                let resp = handler(&rq);
                if write_response(&mut w, &resp, keep, rq.method == "HEAD").is_err() || !keep {
                    let _ = w.shutdown(std::net::Shutdown::Write);
                    return;
                }
            }
        }
    }
}

/// Reads and discards what a refused client still sends (at most 1 MiB, for at most a
/// second) before the connection closes: closing with unread bytes makes the kernel reset the
/// connection, and the client would lose the answer explaining the refusal.
fn linger(s: &mut TcpStream) {
    let _ = s.set_read_timeout(Some(Duration::from_millis(200)));
    let start = std::time::Instant::now();
    let (mut buf, mut left) = ([0u8; 16 << 10], 1usize << 20);
    while left > 0 && start.elapsed() < Duration::from_secs(1) {
        match s.read(&mut buf) {
            Ok(0) | Err(_) => return,
            Ok(k) => left = left.saturating_sub(k),
        }
    }
}

/// The largest body a request (method, path) may carry.
type BodyLimit = dyn Fn(&str, &str) -> usize + Send + Sync;
/// What answers a request.
type Handler = dyn Fn(&Request) -> Response + Send + Sync;

/// Serves `listener` until the process ends: each connection on its own thread (at most
/// `lim.connections` at once), each request answered by `handler`.
pub fn serve(
    listener: TcpListener,
    lim: Limits,
    max_body: impl Fn(&str, &str) -> usize + Send + Sync + 'static,
    handler: impl Fn(&Request) -> Response + Send + Sync + 'static,
) {
    let open = Arc::new(AtomicUsize::new(0));
    let max_body: Arc<BodyLimit> = Arc::new(max_body);
    let handler: Arc<Handler> = Arc::new(handler);
    for stream in listener.incoming() {
        let Ok(stream) = stream else {
            // out of descriptors and the like: wait a moment rather than spin
            std::thread::sleep(Duration::from_millis(10));
            continue;
        };
        while open.load(Ordering::Acquire) >= lim.connections {
            std::thread::sleep(Duration::from_millis(2));
        }
        open.fetch_add(1, Ordering::AcqRel);
        let (open, max_body, handler) = (open.clone(), max_body.clone(), handler.clone());
        let spawned = std::thread::Builder::new()
            .name("http".into())
            .spawn(move || {
                connection(stream, &lim, &*max_body, &*handler);
                open.fetch_sub(1, Ordering::AcqRel);
            });
        if spawned.is_err() {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_are_loopback_names_or_ip_literals() {
        for ok in [
            "localhost",
            "localhost:8470",
            "LOCALHOST.",
            "app.localhost:1",
            "127.0.0.1",
            "127.0.0.1:8470",
            "192.168.1.7:80",
            "[::1]",
            "[::1]:8470",
        ] {
            assert!(allowed_host(ok), "{ok}");
        }
        for bad in [
            "evil.example",
            "evil.example:8470",
            "localhost.evil.example",
            "127.0.0.1.nip.io",
            "[::1",
            "[zz]:80",
            "localhost:port",
            "",
        ] {
            assert!(!allowed_host(bad), "{bad}");
        }
    }

    /// A server on an ephemeral port answering "ok <path>" and echoing bodies up to 16 bytes.
    fn start() -> String {
        let l = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = l.local_addr().unwrap().to_string();
        let lim = Limits {
            idle: Duration::from_secs(2),
            ..Limits::default()
        };
        std::thread::spawn(move || {
            serve(
                l,
                lim,
                |_, _| 16,
                |rq| {
                    let mut b = format!("ok {}", rq.path).into_bytes();
                    b.extend_from_slice(&rq.body);
                    Response::new(200, "text/plain", b)
                },
            )
        });
        addr
    }

    fn raw(addr: &str, bytes: &[u8]) -> String {
        let mut s = TcpStream::connect(addr).unwrap();
        s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
        let _ = s.write_all(bytes);
        let _ = s.shutdown(std::net::Shutdown::Write);
        let mut out = Vec::new();
        let _ = s.read_to_end(&mut out);
        String::from_utf8_lossy(&out).into_owned()
    }

    #[test]
    fn every_size_a_request_claims_is_bounded() {
        let a = start();
        let ok = raw(
            &a,
            b"GET /x?q=1 HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
        );
        assert!(
            ok.starts_with("HTTP/1.1 200") && ok.ends_with("ok /x"),
            "{ok}"
        );
        let body = raw(&a, b"POST /y HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 3\r\nConnection: close\r\n\r\nabc");
        assert!(body.ends_with("ok /yabc"), "{body}");
        for (req, status) in [
            // 10^18 bytes claimed: refused before any allocation
            ("POST / HTTP/1.1\r\nHost: localhost\r\nContent-Length: 1000000000000000000\r\n\r\n".to_string(), "413"),
            ("GET / HTTP/1.1\r\nHost: localhost\r\nContent-Length: 17\r\n\r\n".into(), "413"),
            ("GET / HTTP/1.1\r\nHost: localhost\r\nContent-Length: 99999999999999999999999\r\n\r\n".into(), "400"),
            ("GET / HTTP/1.1\r\nHost: localhost\r\nContent-Length: -1\r\n\r\n".into(), "400"),
            ("GET / HTTP/1.1\r\nHost: localhost\r\nContent-Length: 1\r\nContent-Length: 2\r\n\r\n".into(), "400"),
            ("GET / HTTP/1.1\r\nHost: localhost\r\nTransfer-Encoding: chunked\r\n\r\n".into(), "411"),
            (format!("GET /{} HTTP/1.1\r\nHost: localhost\r\n\r\n", "a".repeat(9000)), "414"),
            (format!("GET / HTTP/1.1\r\nHost: localhost\r\nX: {}\r\n\r\n", "a".repeat(40000)), "431"),
            (format!("GET / HTTP/1.1\r\nHost: localhost\r\n{}\r\n", "X: 1\r\n".repeat(101)), "431"),
            ("GET / HTTP/1.1\r\n\r\n".into(), "400"),
            ("GET / HTTP/1.1\r\nHost: evil.example\r\n\r\n".into(), "421"),
            ("GET / HTTP/1.1\r\nHost: localhost\r\nHost: localhost\r\n\r\n".into(), "400"),
            ("GET / HTTP/2.0\r\nHost: localhost\r\n\r\n".into(), "505"),
            ("get / HTTP/1.1\r\nHost: localhost\r\n\r\n".into(), "400"),
            ("NONSENSE\r\n\r\n".into(), "400"),
            ("GET / HTTP/1.1\r\nHost: localhost\r\nno colon\r\n\r\n".into(), "400"),
            ("GET /\u{ff} HTTP/1.1\r\nHost: localhost\r\n\r\n".into(), "200"),
        ] {
            let got = raw(&a, req.as_bytes());
            assert!(
                got.starts_with(&format!("HTTP/1.1 {status} ")),
                "{:?} -> {got:?}",
                &req[..req.len().min(80)]
            );
        }
        // invalid UTF-8 in the request line
        let got = raw(&a, b"GET /\xff HTTP/1.1\r\nHost: localhost\r\n\r\n");
        assert!(got.starts_with("HTTP/1.1 400 "), "{got}");
        // keep-alive: two requests on one connection, then the server still answers
        let two = raw(
            &a,
            b"GET /1 HTTP/1.1\r\nHost: localhost\r\n\r\nGET /2 HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n",
        );
        assert!(two.contains("ok /1") && two.ends_with("ok /2"), "{two}");
        // a client that stalls mid-request is dropped after the idle time, others go on
        let mut stall = TcpStream::connect(&a).unwrap();
        stall.write_all(b"GET / HTTP/1.1\r\nHost: loc").unwrap();
        let ok = raw(&a, b"GET /z HTTP/1.0\r\n\r\n");
        assert!(ok.ends_with("ok /z"), "{ok}");
        stall
            .set_read_timeout(Some(Duration::from_secs(10)))
            .unwrap();
        let mut rest = Vec::new();
        let _ = stall.read_to_end(&mut rest);
        assert!(rest.is_empty(), "{}", String::from_utf8_lossy(&rest));
    }
}

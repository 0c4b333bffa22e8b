//! A headless Chromium driven over the DevTools protocol (CDP) on a websocket: navigate, evaluate JavaScript,
//! emulate a screen size, take screenshots. Enough for the dashboard test; not a general client.

use anyhow::{bail, Context};
use base64::Engine;
use serde_json::{json, Value};
use std::io::{BufRead, BufReader};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// The Chromium binary: `MDD_CHROMIUM`, else `chromium`, `chromium-browser` or `google-chrome` on `PATH`.
pub fn find_chromium() -> Option<PathBuf> {
    if let Some(p) = std::env::var_os("MDD_CHROMIUM") {
        return Some(PathBuf::from(p));
    }
    let path = std::env::var_os("PATH")?;
    ["chromium", "chromium-browser", "google-chrome"]
        .iter()
        .flat_map(|name| std::env::split_paths(&path).map(move |dir| dir.join(name)))
        .find(|p| p.is_file())
}

/// One headless browser with one page, killed when dropped.
pub struct Browser {
    child: Child,
    ws: WebSocket<MaybeTlsStream<TcpStream>>,
    next_id: u64,
    /// Uncaught JavaScript exceptions the page reported (Runtime.exceptionThrown).
    pub exceptions: Vec<String>,
    _profile: tempfile::TempDir,
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Chromium prints `DevTools listening on ws://HOST:PORT/devtools/browser/ID` on stderr once it is up.
fn wait_for_devtools(child: &mut Child, timeout: Duration) -> anyhow::Result<String> {
    let stderr = child
        .stderr
        .take()
        .context("chromium's stderr is not piped")?;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut sent = false;
        let mut seen = Vec::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            if !sent {
                if let Some(url) = line.split("DevTools listening on ").nth(1) {
                    sent = tx.send(Ok(url.trim().to_string())).is_ok();
                } else {
                    seen.push(line);
                }
            }
            // Keep draining so that chromium never blocks on a full pipe.
        }
        if !sent {
            let _ = tx.send(Err(seen.join("\n")));
        }
    });
    match rx.recv_timeout(timeout) {
        Ok(Ok(url)) => Ok(url),
        Ok(Err(log)) => bail!("chromium exited before opening DevTools:\n{log}"),
        Err(_) => bail!("chromium did not open DevTools within {timeout:?}"),
    }
}

/// `GET path` from DevTools' HTTP endpoint. It answers with a Content-Length and may keep the connection
/// open, so read exactly that many bytes.
fn devtools_get(addr: std::net::SocketAddr, path: &str) -> anyhow::Result<String> {
    use std::io::{Read, Write};
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_secs(2))?;
    s.set_read_timeout(Some(Duration::from_secs(5)))?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n"
    )?;
    let mut r = BufReader::new(s);
    let mut status = String::new();
    r.read_line(&mut status)?;
    if !status.contains(" 200 ") {
        bail!("DevTools answered {path} with {}", status.trim());
    }
    let mut length = None;
    loop {
        let mut line = String::new();
        r.read_line(&mut line)?;
        let line = line.trim_end();
        if line.is_empty() {
            break;
        }
        if let Some((k, v)) = line.split_once(':') {
            if k.eq_ignore_ascii_case("content-length") {
                length = Some(v.trim().parse::<usize>()?);
            }
        }
    }
    let length = length.context("DevTools sent no Content-Length")?;
    let mut body = vec![0; length];
    r.read_exact(&mut body)?;
    Ok(String::from_utf8(body)?)
}

impl Browser {
    pub fn launch(chromium: &Path) -> anyhow::Result<Browser> {
        let profile = tempfile::tempdir()?;
        let mut child = Command::new(chromium)
            .args([
                "--headless",
                // Tests often run as root in containers, where the sandbox cannot start.
                "--no-sandbox",
                "--disable-gpu",
                "--disable-dev-shm-usage",
                "--no-first-run",
                "--no-default-browser-check",
                "--hide-scrollbars",
                "--mute-audio",
                "--remote-debugging-port=0",
            ])
            .arg(format!("--user-data-dir={}", profile.path().display()))
            .arg("about:blank")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .with_context(|| format!("starting {}", chromium.display()))?;
        let browser_url = wait_for_devtools(&mut child, Duration::from_secs(60))?;
        let host = browser_url
            .strip_prefix("ws://")
            .and_then(|r| r.split('/').next())
            .with_context(|| format!("unexpected DevTools address {browser_url}"))?;
        let addr: std::net::SocketAddr = host
            .parse()
            .with_context(|| format!("DevTools host {host} is not an address"))?;
        let page_url = crate::wait_for("the page target", Duration::from_secs(30), || {
            let body = devtools_get(addr, "/json/list").ok()?;
            let targets: Value = serde_json::from_str(&body).ok()?;
            targets
                .as_array()?
                .iter()
                .find(|t| t["type"] == "page")
                .and_then(|t| t["webSocketDebuggerUrl"].as_str().map(str::to_string))
        })?;
        let (mut ws, _) =
            tungstenite::connect(page_url.as_str()).context("connecting to the page target")?;
        if let MaybeTlsStream::Plain(s) = ws.get_mut() {
            s.set_read_timeout(Some(Duration::from_secs(60)))?;
        }
        let mut b = Browser {
            child,
            ws,
            next_id: 0,
            exceptions: vec![],
            _profile: profile,
        };
        b.call("Page.enable", json!({}))?;
        b.call("Runtime.enable", json!({}))?;
        Ok(b)
    }

    /// Send a command and wait for its answer, noting events that arrive meanwhile.
    pub fn call(&mut self, method: &str, params: Value) -> anyhow::Result<Value> {
        self.next_id += 1;
        let id = self.next_id;
        let msg = json!({ "id": id, "method": method, "params": params }).to_string();
        self.ws
            .send(Message::Text(msg.into()))
            .with_context(|| format!("sending {method}"))?;
        loop {
            let reply = self
                .ws
                .read()
                .with_context(|| format!("waiting for the answer to {method}"))?;
            let Message::Text(text) = reply else { continue };
            let v: Value = serde_json::from_str(text.as_str())?;
            if v["method"] == "Runtime.exceptionThrown" {
                let d = &v["params"]["exceptionDetails"];
                self.exceptions.push(format!(
                    "{} {}",
                    d["text"].as_str().unwrap_or(""),
                    d["exception"]["description"].as_str().unwrap_or("")
                ));
            }
            if v["id"].as_u64() != Some(id) {
                continue;
            }
            if let Some(err) = v.get("error") {
                bail!("{method} failed: {err}");
            }
            return Ok(v["result"].clone());
        }
    }

    /// Evaluate an expression in the page (promises are awaited) and return its value as JSON.
    pub fn eval(&mut self, expression: &str) -> anyhow::Result<Value> {
        let r = self.call(
            "Runtime.evaluate",
            json!({ "expression": expression, "returnByValue": true, "awaitPromise": true }),
        )?;
        if let Some(e) = r.get("exceptionDetails") {
            bail!("evaluating `{expression}` threw: {e}");
        }
        Ok(r["result"]["value"].clone())
    }

    /// Open `url` and wait until the document has loaded.
    pub fn navigate(&mut self, url: &str) -> anyhow::Result<()> {
        let r = self.call("Page.navigate", json!({ "url": url }))?;
        if let Some(e) = r.get("errorText") {
            bail!("navigating to {url}: {e}");
        }
        self.wait_until(
            &format!("{url} to load"),
            Duration::from_secs(30),
            "document.readyState === 'complete'",
        )
    }

    /// Open `path` on the dashboard at `http`, log in with `token` on the login page it sends the browser
    /// to, and wait until `path` has loaded again, now logged in.
    pub fn log_in(
        &mut self,
        http: std::net::SocketAddr,
        token: &str,
        path: &str,
    ) -> anyhow::Result<()> {
        self.navigate(&format!("http://{http}{path}"))?;
        let at = self.eval("location.pathname")?;
        anyhow::ensure!(
            at == "/login",
            "{path} did not ask for a login (at {at}); is the dashboard anonymous?"
        );
        let submit = format!(
            "document.getElementById('token').value = {}; document.getElementById('login').submit(); true",
            serde_json::to_string(token)?
        );
        match self.eval(&submit) {
            Ok(_) => {}
            Err(e) if is_navigation(&e) => {}
            Err(e) => return Err(e),
        }
        self.wait_until(
            &format!("{path} after the login"),
            Duration::from_secs(30),
            &format!(
                "location.pathname + location.search === {} && document.readyState === 'complete'",
                serde_json::to_string(path)?
            ),
        )
    }

    /// Poll a JavaScript condition until it is true.
    pub fn wait_until(
        &mut self,
        what: &str,
        timeout: Duration,
        condition: &str,
    ) -> anyhow::Result<()> {
        let start = Instant::now();
        loop {
            match self.eval(condition) {
                Ok(Value::Bool(true)) => return Ok(()),
                Ok(_) => {}
                // A click that navigates (a link, a button) replaces the page under an evaluation in flight;
                // the condition is then asked of the next page.
                Err(e) if is_navigation(&e) => {}
                Err(e) => return Err(e),
            }
            if start.elapsed() > timeout {
                bail!("timed out after {timeout:?} waiting for {what} (`{condition}`)");
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Emulate a screen of `width`×`height` CSS pixels (a phone when `mobile`).
    pub fn set_viewport(
        &mut self,
        width: u32,
        height: u32,
        scale: f64,
        mobile: bool,
    ) -> anyhow::Result<()> {
        self.call(
            "Emulation.setDeviceMetricsOverride",
            json!({ "width": width, "height": height, "deviceScaleFactor": scale, "mobile": mobile }),
        )?;
        Ok(())
    }

    /// A PNG of the viewport, or of the whole page when `full_page`; returns its bytes after writing `path`.
    pub fn screenshot(&mut self, path: &Path, full_page: bool) -> anyhow::Result<Vec<u8>> {
        let mut params = json!({ "format": "png" });
        if full_page {
            let m = self.call("Page.getLayoutMetrics", json!({}))?;
            let size = &m["cssContentSize"];
            params["captureBeyondViewport"] = json!(true);
            params["clip"] = json!({
                "x": 0, "y": 0,
                "width": size["width"], "height": size["height"], "scale": 1
            });
        }
        let r = self.call("Page.captureScreenshot", params)?;
        let data = r["data"].as_str().context("the screenshot has no data")?;
        let png = base64::engine::general_purpose::STANDARD
            .decode(data)
            .context("the screenshot is not base64")?;
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir)?;
        }
        std::fs::write(path, &png).with_context(|| format!("writing {}", path.display()))?;
        Ok(png)
    }
}

/// The errors of an evaluation whose page navigated away while it ran.
fn is_navigation(e: &anyhow::Error) -> bool {
    let msg = e.to_string();
    msg.contains("Inspected target navigated or closed")
        || msg.contains("Cannot find context with specified id")
        || msg.contains("Execution context was destroyed")
}

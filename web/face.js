/* The robot face page: a face, the program's message and buttons, over a websocket.
 *
 * Stable hooks (tests drive these; keep them):
 *   #face                 the face (SVG); gets class "blink" while blinking
 *   #eye-left, #eye-right the eyes; their .pupil elements move to look around
 *   #message              the program's current `show` text
 *   #buttons button       one button per label of `buttons`, text = label,
 *                         attribute data-label = label
 *   #status               connection status text
 *   body[data-connected]  "true" while the websocket is open, else "false"
 *   body[data-state]      the program's state
 *   body[data-expression] "neutral" | "happy" | "waiting" | "done"
 *
 * Protocol: the server sends {"type":"screen","show":S,"buttons":[...],"state":S};
 * a tap sends {"type":"tap","label":LABEL}. The page reconnects by itself
 * (backoff 0.5 s doubling to 5 s) when the server goes away. The access token,
 * if the page was opened with ?token=..., is passed on to the websocket.
 */
(function () {
  "use strict";
  const body = document.body;
  const face = document.getElementById("face");
  const message = document.getElementById("message");
  const buttons = document.getElementById("buttons");
  const status = document.getElementById("status");
  const pupils = Array.from(document.querySelectorAll(".pupil"));
  let socket = null;
  let delay = 500;

  function expressionOf(state) {
    if (/^(stop|done|end)/.test(state)) return "done";
    if (/^(wait|pause)/.test(state)) return "waiting";
    return state ? "happy" : "neutral";
  }

  function render(screen) {
    message.textContent = screen.show || "";
    body.dataset.state = screen.state || "";
    body.dataset.expression = expressionOf(screen.state || "");
    buttons.replaceChildren();
    for (const label of screen.buttons || []) {
      const button = document.createElement("button");
      button.type = "button";
      button.textContent = label;
      button.dataset.label = label;
      button.addEventListener("pointerup", function (event) {
        event.preventDefault();
        send({ type: "tap", label: label });
      });
      buttons.appendChild(button);
    }
  }

  function send(obj) {
    if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(obj));
  }

  function connect() {
    const token = new URLSearchParams(location.search).get("token");
    const scheme = location.protocol === "https:" ? "wss:" : "ws:";
    const url = scheme + "//" + location.host + "/ws" + (token ? "?token=" + encodeURIComponent(token) : "");
    socket = new WebSocket(url);
    socket.onopen = function () {
      delay = 500;
      body.dataset.connected = "true";
      status.textContent = "connected";
    };
    socket.onmessage = function (event) {
      let data;
      try { data = JSON.parse(event.data); } catch (e) { return; }
      if (data && data.type === "screen") render(data);
    };
    socket.onclose = function () {
      body.dataset.connected = "false";
      status.textContent = "reconnecting…";
      setTimeout(connect, delay);
      delay = Math.min(delay * 2, 5000);
    };
  }

  function blink() {
    face.classList.add("blink");
    setTimeout(function () { face.classList.remove("blink"); }, 150);
    setTimeout(blink, 2500 + Math.random() * 3000);
  }

  function look() {
    const dx = (Math.random() - 0.5) * 30, dy = (Math.random() - 0.5) * 16;
    for (const pupil of pupils) pupil.style.transform = "translate(" + dx + "px," + dy + "px)";
    setTimeout(look, 1500 + Math.random() * 2500);
  }

  connect();
  setTimeout(blink, 2000);
  setTimeout(look, 1000);
})();

// The API token, handed over the way Jupyter does it: the server prints the dashboard's URL with
// ?token=...; the dashboard keeps the token in localStorage, takes it out of the address bar (and so out of
// the history and of bookmarks), and also keeps it in a SameSite=Strict cookie for this port, which the
// station accepts for viewing only (the WebSocket and the 3D scene's iframe cannot send a header).
// Changes always send it as "Authorization: Bearer".

const TOKEN_KEY = "wingbeat.token";
const COOKIE = `wingbeat-token-${location.port || (location.protocol === "https:" ? "443" : "80")}`;

/** Keep ``token`` (localStorage and the viewing cookie). */
export function saveToken(token: string): void {
  localStorage.setItem(TOKEN_KEY, token);
  document.cookie = `${COOKIE}=${encodeURIComponent(token)}; path=/; SameSite=Strict`;
}

/** The token of the address bar (then removed from it and kept), else the kept one, else "". ``fresh`` is
 * true when the viewing cookie was not set before this page loaded (pages loaded meanwhile went without). */
export function adoptToken(): { token: string; fresh: boolean } {
  const fresh = !document.cookie.split("; ").some((c) => c.startsWith(`${COOKIE}=`));
  const params = new URLSearchParams(location.search);
  const fromUrl = params.get("token");
  if (fromUrl !== null) {
    params.delete("token");
    const query = params.toString();
    history.replaceState(history.state, "", `${location.pathname}${query ? `?${query}` : ""}${location.hash}`);
  }
  const token = fromUrl ?? localStorage.getItem(TOKEN_KEY) ?? "";
  if (token) saveToken(token);
  return { token, fresh: fresh && token !== "" };
}

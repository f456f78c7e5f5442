// Vite build of the dashboard into dist/ (served by FastAPI at /). `npm run dev` proxies the API,
// the WebSocket and the viser scene to a server on 127.0.0.1:8000 (e.g. `wingbeat demo`).
import { defineConfig } from "vite";

const backend = "http://127.0.0.1:8000";

export default defineConfig({
  base: "/",
  build: { outDir: "dist", emptyOutDir: true, target: "es2022", sourcemap: true },
  server: {
    proxy: {
      "/api": backend,
      "/viser": { target: backend, ws: true },
      "/ws": { target: backend, ws: true },
    },
  },
});
